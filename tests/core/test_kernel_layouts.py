"""A frozen kernel (the loop process's, after warm-up) takes every reference layout the public
steps accept, with the same numbers: arrays numba or pickle made (whose dtype is equal to, but
not, numpy's own instance), read-only and strided arrays, (1, 3) rows, lists and scalars.  A
layout nobody warmed would raise inside a period and trip the machine (it did: the identify
excitation's references reached the loop that way).  Run in a child process, as freezing is for
a whole process."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from tests.paths import ROOT

CHILD = textwrap.dedent(
    """
    import pickle
    import numpy as np
    from arcsync_core.warmup import freeze, warm_up
    from arcsync_core.controllers import Measurement, Reference
    from arcsync_core.estimators import VelocityEstimator
    from arcsync_core.trajectory import plan_move
    from server.config.building import build

    warm_up(batch=False)
    freeze()
    _, scenario, controllers = build(sys_argv_config)
    move = plan_move([0.0, 0.0, 0.0], [30.0, 30.0, 30.0], "cycloidal", duration_s=1.0)
    xd, vd, ad = (np.ascontiguousarray(a, dtype=np.float64) for a in move.sample(0.3))
    x = xd[None, :] - 0.05
    wide = np.zeros((3, 2))
    wide[:, 0] = ad

    def readonly(a):
        b = a.copy()
        b.flags.writeable = False
        return b

    layouts = {
        "plain": (xd, vd, ad),
        "pickled": tuple(pickle.loads(pickle.dumps(a)) for a in (xd, vd, ad)),
        "readonly": tuple(readonly(a) for a in (xd, vd, ad)),
        "strided": (xd, vd, wide[:, 0]),
        "rows": (xd[None, :], vd[None, :], ad[None, :]),
        "lists": (xd.tolist(), vd.tolist(), ad.tolist()),
    }
    for name, ctrl in controllers.items():
        state = ctrl.init(x)
        expected, _ = ctrl.step(state, Measurement(x, vd[None, :]), Reference(*layouts["plain"]), 1e-3)
        for layout, refs in layouts.items():
            command, _ = ctrl.step(state, Measurement(x, vd[None, :]), Reference(*refs), 1e-3)
            assert np.array_equal(command, expected), (name, layout, command, expected)
    estimator = VelocityEstimator()
    est = estimator.init(x)
    expected, _ = estimator.step(est, x, 1e-3, ad)
    for layout, refs in layouts.items():
        velocity, _ = estimator.step(est, x, 1e-3, refs[2])
        assert np.array_equal(velocity, expected), (layout, velocity, expected)
    print("ok")
    """
)


def test_a_frozen_kernel_takes_every_reference_layout_with_the_same_numbers() -> None:
    script = f"sys_argv_config = {str(ROOT / 'configs' / 'reference.yaml')!r}\n" + CHILD
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-3000:]
