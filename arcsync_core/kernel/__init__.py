"""The per-period arithmetic, compiled: plant, velocity estimators, controllers, metrics.

One implementation of everything a control period computes, written as scalar loops over the
three axes and compiled with numba (``njit``, cached on disk next to the sources).  Every user
runs these same functions: the numpy-facing APIs (:func:`arcsync_core.plant.plant_step`,
:meth:`VelocityEstimator.step`, the controllers' ``step``) call them for any number of trials,
and :func:`arcsync_core.simulate.simulate` runs whole trials in compiled code
(:mod:`.closed_loop`), in parallel over the cores it is given.

Why compiled: a period is a few hundred floating-point operations on 3-element arrays; as numpy
calls that is ~100 calls of ~1 µs of overhead each, as compiled code well under 10 µs.

Modules: ``jit`` (the typed decorator and the compile switch), ``exp_kernel`` (a branch-free
exp for the friction sub-steps, so that the batch's loop over them vectorises), ``plant_kernel``,
``estimator_kernel``, ``controller_kernel``, ``metrics_kernel``, ``period_kernel`` (the live
loop's own per-period work: reference samples, errors, interlock screens, trace row),
``live_kernel`` (the live loop's armed period in one call: estimate, command-lag prediction,
controller step and screens on the machine's state arrays, in place),
``closed_loop`` (the batch over blocks of trials), ``warmup`` (compile or load every function before a
loop's first period, and say how long that took).  Numbers in, numbers out: no I/O, no clock,
no randomness (noise is drawn by the caller with numpy, so the streams stay those of the numpy
code).
"""
