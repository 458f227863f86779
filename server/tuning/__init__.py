"""Tuning campaigns (``arcsync tune``, ``POST /api/tuning``): the space file, the evaluations
Dask runs, their record in SQLite, the Pareto figure, the held-out check and the tuned config.

A layer of its own between the loop and the service: it uses the config, the core and the
machine's lag predictor, never the live loop (a campaign runs offline on simulated plants).
Modules: ``gains`` (the searchable gains and their config keys), ``space`` (the space file,
validated), ``lagged`` (the closed loop with a one-period command lag), ``evaluate`` (one
candidate over every family, as a worker runs it), ``cluster`` (a LocalCluster or a scheduler),
``store`` (SQLite), ``figure`` (the Pareto PNG), ``campaign`` (ask/tell in generations, the
held-out check), ``report`` (the side-by-side table), ``write_config`` (a new config beside the old).
"""
