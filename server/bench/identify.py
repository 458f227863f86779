"""``arcsync bench identify``: identification on the live sim HAL against the plant's known truth.

For each seed: start the real server on a copy of the config with ``sim.seed`` set (its plant is
that seed's draw, computed here the way the HAL does), enable, ``POST /api/identify``, compare
the estimates with the truth, apply them, and run ARC for 100 trials on that plant twice, side
by side: from the config's own nominal values and boxes, and from the identified ones (the file
the apply wrote).  The trials differ in where within an encoder count each axis starts.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import yaml

from arcsync_core.plant import PlantState, PlantTruth
from arcsync_core.simulate import SimResult, simulate
from server.bench.launcher import ServiceBenchError, copy_config, running_server
from server.config.building import build
from server.hal.sim import SimHal

TOKEN = "bench-identify-0123456789abcdef"
IDENTIFY_TIMEOUT_S = 180.0


def arc_on_plant(config: Path | str, truth: PlantTruth, n_trials: int, seed: int) -> SimResult:
    """ARC of ``config`` over ``n_trials`` trials of the one plant ``truth`` (shape (1, 3)).

    The trials differ in where within an encoder count each axis starts (uniform, from
    ``seed``), which changes every quantised reading the controller sees.
    """
    _, scenario, controllers = build(config)
    trials = PlantTruth(
        *(
            np.repeat(getattr(truth, f), n_trials, axis=0)
            for f in ("theta1_v_s2_mm", "theta2_v_s_mm", "coulomb_v", "static_v")
        )
    )
    offsets = np.random.default_rng(seed).uniform(0.0, scenario.plant.encoder_mm_per_count, (n_trials, 3))
    return simulate(
        scenario, controllers["arc"], n_trials, seed, truth=trials, initial_state=PlantState.at_rest(n_trials, offsets)
    )


def _arc_batch(config: Path, truth: PlantTruth, n_trials: int, seed: int) -> dict[str, Any]:
    s = arc_on_plant(config, truth, n_trials, seed).metrics.summary()
    return {k: s[k] for k in ("max_tracking_error_mm", "max_sync_error_mm", "estimates_in_bounds")}


def identify_seed(config: Path, seed: int, n_trials: int, workdir: Path) -> dict[str, Any]:
    """One seed: the live identification, its errors against the truth, and the two ARC batches."""
    data = yaml.safe_load(config.read_text(encoding="utf-8"))
    data.setdefault("sim", {})["seed"] = seed
    data.setdefault("server", {})["data_dir"] = "data"
    data["server"].setdefault("console", {})["enabled"] = False
    source = workdir / "source"
    source.mkdir()
    src = source / f"seed{seed}.yaml"
    src.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    run_dir = workdir / "run"
    run_dir.mkdir()
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with (
        running_server(copy_config(src, run_dir), TOKEN, log_path=run_dir / "server.log") as server,
        httpx.Client(base_url=server.url, timeout=IDENTIFY_TIMEOUT_S, headers=headers) as client,
    ):
        client.post("/api/enable").raise_for_status()
        t0 = time.monotonic()
        response = client.post("/api/identify", json={})
        wall_s = time.monotonic() - t0
        if response.status_code != 200:
            raise ServiceBenchError(f"seed {seed}: identify answered {response.status_code}: {response.text}")
        session = response.json()
        applied = client.post(f"/api/identify/{session['id']}/apply")
        applied.raise_for_status()
        identified_config = Path(applied.json()["config_path"])
    _, scenario, _ = build(src)
    truth = SimHal.from_seed(scenario.plant, scenario.sample_period_s, seed).truth
    errors = []
    for a, fit in enumerate(session["result"]["axes"]):
        errors.append(
            {
                "axis": a,
                "theta1_error": fit["theta1_v_s2_mm"] / truth.theta1_v_s2_mm[0, a] - 1,
                "theta2_error": fit["theta2_v_s_mm"] / truth.theta2_v_s_mm[0, a] - 1,
                "coulomb_error_v": max(
                    abs(fit["coulomb_positive_v"] - truth.coulomb_v[0, a]),
                    abs(fit["coulomb_negative_v"] - truth.coulomb_v[0, a]),
                ),
                "nrmse": fit["nrmse"],
            }
        )
    return {
        "seed": seed,
        "excitation_s": session["excitation"]["duration_s"],
        "wall_s": wall_s,
        "axes": errors,
        "arc_config_box": _arc_batch(src, truth, n_trials, seed),
        "arc_identified": _arc_batch(identified_config, truth, n_trials, seed),
    }


def run_identify_bench(config: Path, seeds: list[int], n_trials: int = 100) -> dict[str, Any]:
    results = []
    for seed in seeds:
        with tempfile.TemporaryDirectory(prefix="arcsync-identify-") as tmp:
            results.append(identify_seed(config, seed, n_trials, Path(tmp)))
    worst = {
        "theta1_error": max(abs(a["theta1_error"]) for r in results for a in r["axes"]),
        "theta2_error": max(abs(a["theta2_error"]) for r in results for a in r["axes"]),
        "coulomb_error_v": max(a["coulomb_error_v"] for r in results for a in r["axes"]),
    }
    return {"config": str(config), "trials": n_trials, "seeds": results, "worst": worst}


def format_identify_bench(figures: dict[str, Any]) -> str:
    lines = [
        f"identification on the live sim HAL ({figures['config']}), ARC over {figures['trials']} trials",
        "seed  axis  θ1 err   θ2 err   f err [mV]  NRMSE",
    ]
    for r in figures["seeds"]:
        for a in r["axes"]:
            lines.append(
                f"{r['seed']:>4}  {a['axis']:>4}  {100 * a['theta1_error']:+6.2f}%  "
                f"{100 * a['theta2_error']:+6.2f}%  {1e3 * a['coulomb_error_v']:9.2f}  {a['nrmse']:.4f}"
            )
    w = figures["worst"]
    lines.append(
        f"worst: θ1 {100 * w['theta1_error']:.2f} % (need < 5), θ2 {100 * w['theta2_error']:.2f} % "
        f"(< 5), Coulomb {1e3 * w['coulomb_error_v']:.1f} mV (< 50)"
    )
    lines.append("seed  excitation  ARC max e / e_s [µm]: config box    identified box   ratio e (identified/config)")
    for r in figures["seeds"]:
        c, i = r["arc_config_box"], r["arc_identified"]
        lines.append(
            f"{r['seed']:>4}  {r['excitation_s']:6.1f} s    "
            f"{1e3 * c['max_tracking_error_mm']:6.1f} / {1e3 * c['max_sync_error_mm']:5.1f}     "
            f"{1e3 * i['max_tracking_error_mm']:6.1f} / {1e3 * i['max_sync_error_mm']:5.1f}     "
            f"{i['max_tracking_error_mm'] / c['max_tracking_error_mm']:.2f}"
            f"{'' if i['estimates_in_bounds'] else '  (estimates left the box)'}"
        )
    lines.append("goal: max e ≤ 60 µm, max e_s ≤ 30 µm, estimates inside their boxes")
    return "\n".join(lines)
