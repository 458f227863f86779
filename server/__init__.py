"""arcsync's server: the control loop, its hardware, the service around it, and the API and console on top.

Layers, lowest first; a module imports only from its own layer and the ones below it (never
upward), which ``tests/server/test_layers.py`` checks:

- ``arcsync_core``: numerics (plant, trajectories, controllers, estimators, identification); no I/O.
- ``server.config``: the YAML config, validated (pydantic), and the core objects it builds.  A leaf.
- ``server.auth``: the write token and the bind check.  A leaf.
- ``server.client``: the Python client of the REST API (httpx and the standard library only).  A leaf.
- ``server.hal``: the hardware layers behind one protocol: ``sim`` and ``canopen/``.
- ``server.machine``: the state machine, safety limits, commands and the trace format; no clock, no process.
- ``server.estop``: the e-stop's shared-memory channel and its own listener process.
- ``server.loop``: the loop process that runs the machine every period, and the API's handle on it.
- ``server.tuning``: tuning campaigns (Optuna, Dask, SQLite) on simulated plants; never the live loop.
- ``server.service``: every action on the machine (REST and console share it), the move book,
  recording into SQLite, audit, retention, identification runs, experiments.
- ``server.api`` and ``server.console``: FastAPI routes over the service; the viser console.
- ``server.cli``: ``arcsync`` (serve, sim, bench, ...).  ``server.bench``: the benchmarks and the
  one server launcher they share with the tests.
"""
