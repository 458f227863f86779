"""The space file refused at the edge naming the key, the value and the bound; the tuned config
written beside the old one, never over it, and loading back with exactly the point."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from arcsync_core.errors import ConfigError
from server.config import load_config
from server.tuning.space import load_space
from server.tuning.write_config import edit_text, write_beside
from tests.paths import CONFIGS, REFERENCE

GOOD: dict[str, Any] = {
    "generation": 4,
    "gains": {"k_v_s_mm": {"low": 0.1, "high": 1.0, "scale": "log"}, "ks_1_s": {"low": 0.0, "high": 50.0}},
    "families": [{"name": "reference"}, {"name": "heavy", "overrides": {"plant.theta_draw_range": [1.8, 2.2]}}],
}


def write(tmp_path: Path, data: dict[str, Any] | str) -> Path:
    path = tmp_path / "space.yaml"
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return path


def refused(tmp_path: Path, data: dict[str, Any] | str) -> str:
    with pytest.raises(ConfigError) as info:
        load_space(write(tmp_path, data), REFERENCE)
    return str(info.value)


def with_gains(gains: dict[str, Any]) -> dict[str, Any]:
    return {**GOOD, "gains": gains}


def test_a_good_space_loads_with_its_families_validated(tmp_path: Path) -> None:
    space = load_space(write(tmp_path, GOOD), REFERENCE)
    assert space.gain_names == ["k_v_s_mm", "ks_1_s"]
    assert [f.name for f in space.families] == ["reference", "heavy"]
    assert space.families[1].config["plant"]["theta_draw_range"] == [1.8, 2.2]
    assert space.families[0].command_lag_cycles == 0


def test_the_shipped_spaces_load() -> None:
    load_space(CONFIGS / "tune-reference.yaml", REFERENCE)
    for name in ("tune-canopen.yaml", "tune-canopen-250.yaml"):
        space = load_space(CONFIGS / name, CONFIGS / "canopen-virtual.yaml")
        assert all(f.command_lag_cycles == 1 for f in space.families)


def test_unknown_gain_is_refused_naming_it(tmp_path: Path) -> None:
    message = refused(tmp_path, with_gains({"k_vs": {"low": 0.1, "high": 1.0}}))
    assert "gains.k_vs: unknown gain" in message and "k_v_s_mm" in message


def test_inverted_bounds_are_refused_naming_key_and_values(tmp_path: Path) -> None:
    message = refused(tmp_path, with_gains({"gamma_d": {"low": 5.0, "high": 1.0}}))
    assert "gains.gamma_d: low 5 is above high 1" in message


def test_nan_bound_is_refused_naming_the_key(tmp_path: Path) -> None:
    text = yaml.safe_dump(GOOD).replace("high: 1.0", "high: .nan")
    message = refused(tmp_path, text)
    assert "gains.k_v_s_mm.high" in message and "finite" in message


def test_a_bound_outside_the_gains_range_is_refused_with_the_bound(tmp_path: Path) -> None:
    message = refused(tmp_path, with_gains({"k_v_s_mm": {"low": 0.1, "high": 50.0}}))
    assert "gains.k_v_s_mm.high: 50 is above the gain's bound 10 V·s/mm" in message


def test_empty_space_is_refused(tmp_path: Path) -> None:
    assert "gains: the space is empty" in refused(tmp_path, with_gains({}))


def test_log_scale_needs_positive_low_and_scale_must_be_known(tmp_path: Path) -> None:
    assert "gains.ks_1_s.low: 0 must be > 0 on scale log" in refused(
        tmp_path, with_gains({"ks_1_s": {"low": 0.0, "high": 10.0, "scale": "log"}})
    )
    assert "gains.ks_1_s.scale" in refused(tmp_path, with_gains({"ks_1_s": {"low": 0.0, "high": 10.0, "scale": "exp"}}))


def test_unknown_keys_and_bad_overrides_are_refused_naming_the_path(tmp_path: Path) -> None:
    assert "genration" in refused(tmp_path, {**GOOD, "genration": 3})
    bad = {**GOOD, "families": [{"name": "x", "overrides": {"plant.theta_drawrange": [1.0, 2.0]}}]}
    message = refused(tmp_path, bad)
    assert "families[0] (x)" in message and "plant.theta_drawrange" in message
    nan = {**GOOD, "families": [{"name": "x", "overrides": {"plant.coulomb_range_v": [0.1, float("nan")]}}]}
    assert "plant.coulomb_range_v[1]" in refused(tmp_path, nan)
    dup = {**GOOD, "families": [{"name": "x"}, {"name": "x"}]}
    assert "appear more than once" in refused(tmp_path, dup)


def test_start_points_must_name_the_spaces_gains_inside_their_bounds(tmp_path: Path) -> None:
    ok = {**GOOD, "start_points": [{"k_v_s_mm": 0.5, "ks_1_s": 10.0}]}
    assert load_space(write(tmp_path, ok), REFERENCE).start_points == ({"k_v_s_mm": 0.5, "ks_1_s": 10.0},)
    missing = {**GOOD, "start_points": [{"k_v_s_mm": 0.5}]}
    assert "start_points[0]: must name exactly the space's gains (missing ['ks_1_s']" in refused(tmp_path, missing)
    outside = {**GOOD, "start_points": [{"k_v_s_mm": 5.0, "ks_1_s": 10.0}]}
    assert "start_points[0].k_v_s_mm: 5 is outside the space's [0.1, 1]" in refused(tmp_path, outside)


def test_write_config_never_overwrites_and_loads_back(tmp_path: Path) -> None:
    config = tmp_path / "reference.yaml"
    config.write_text(REFERENCE.read_text(encoding="utf-8"), encoding="utf-8")
    point = {"k_v_s_mm": 0.4123, "epsilon_d": 3.5, "observer_bandwidth_hz": 70.0, "kp_1_s": 45.0}
    first = write_beside(config, point, 7, "tuned by a test")
    squatter = tmp_path / "reference-tuned-8.yaml"
    squatter.write_text("mine", encoding="utf-8")
    second = write_beside(config, point, 8, "tuned by a test")
    third = write_beside(config, point, 7, "tuned by a test")
    assert first.name == "reference-tuned-7.yaml"
    assert second.name == "reference-tuned-8-2.yaml" and squatter.read_text(encoding="utf-8") == "mine"
    assert third.name == "reference-tuned-7-2.yaml"
    assert config.read_text(encoding="utf-8") == REFERENCE.read_text(encoding="utf-8")
    cfg = load_config(first)
    assert cfg.controllers.arc.k_v_s_mm == [0.4123] * 3  # type: ignore[attr-defined]
    assert cfg.controllers.arc.epsilon_d == [3.5] * 3  # type: ignore[attr-defined]
    assert cfg.velocity_estimator.bandwidth_hz == 70.0
    assert cfg.controllers.sync.kp_1_s == [45.0] * 3
    assert cfg.controllers.ac.k_v_s_mm == load_config(REFERENCE).controllers.ac.k_v_s_mm  # type: ignore[attr-defined]
    text = first.read_text(encoding="utf-8")
    assert text.startswith("# tuned by a test\n")
    assert "k_v_s_mm: [0.4123, 0.4123, 0.4123]" in text
    # Every comment of the original survives the edit.
    assert [ln for ln in REFERENCE.read_text(encoding="utf-8").splitlines() if ln.lstrip().startswith("#")] == [
        ln for ln in text.splitlines()[1:] if ln.lstrip().startswith("#")
    ]


def test_edit_replaces_a_block_list_as_safe_dump_writes_it() -> None:
    original = yaml.safe_load(REFERENCE.read_text(encoding="utf-8"))
    edited = edit_text(yaml.safe_dump(original), {"k_v_s_mm": 0.5, "ks_1_s": 12.0})
    data = yaml.safe_load(edited)
    assert data["controllers"]["arc"]["k_v_s_mm"] == [0.5] * 3
    assert data["controllers"]["sync"]["ks_1_s"] == [12.0] * 3
    # Everything else as it was: AC's own K, kp, the plant.
    for section in ("ac", "sync"):
        for key, value in original["controllers"][section].items():
            if (section, key) != ("sync", "ks_1_s"):
                assert data["controllers"][section][key] == value
    assert data["plant"] == original["plant"]


def test_edit_refuses_a_config_without_the_key() -> None:
    with pytest.raises(ConfigError, match=r"velocity_estimator\.bandwidth_hz"):
        edit_text("sample_period_s: 0.001\n", {"observer_bandwidth_hz": 50.0})


def test_bench_tune_verdict_fails_on_missing_or_incomplete_runs() -> None:
    from server.bench.tune import tune_verdict

    run = {"seconds": 10.0, "evaluated": 200, "best_point": {"k_v_s_mm": 0.3}}
    good = tune_verdict({"1": run, "2": {**run, "seconds": 5.0}}, 200)
    assert good["passed"] and good["speedup"] == 2.0
    slow = tune_verdict({"1": run, "2": {**run, "seconds": 8.0}}, 200)
    assert not slow["passed"] and slow["meets"]["same_best"]
    other = tune_verdict({"1": run, "2": {**run, "seconds": 5.0, "best_point": {"k_v_s_mm": 0.4}}}, 200)
    assert not other["passed"] and not other["same_best"]
    missing = tune_verdict({"1": run}, 200)
    assert not missing["passed"] and missing["speedup"] != missing["speedup"]  # NaN: no figure
    short = tune_verdict({"1": run, "2": {**run, "seconds": 5.0, "evaluated": 150}}, 200)
    assert not short["passed"] and not short["meets"]["complete"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--budget", "0"], "--budget: 0 must be in [1, 100000]"),
        (["--trials", "nan"], "--trials: 'nan' is not an integer"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "not allowed with argument"),
        (["--scheduler", "http://127.0.0.1:8786"], "--scheduler: 'http://127.0.0.1:8786' must be tcp://HOST:PORT"),
        (["--space", "configs/reference.yaml"], "gains"),
    ],
)
def test_tune_flags_and_space_are_refused_before_any_cluster_starts(args: list[str], message: str) -> None:
    import subprocess
    import sys

    from tests.paths import ROOT

    base = {"--config": str(REFERENCE), "--space": str(CONFIGS / "tune-bench.yaml"), "--budget": "2"}
    base.update({"--trials": "1", "--seed": "0"})
    flags = dict(zip(args[::2], args[1::2], strict=True))
    merged = [x for k, v in {**base, **flags}.items() for x in (k, v)]
    out = subprocess.run(
        [sys.executable, "-m", "server.cli", "tune", *merged], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert out.returncode == 2, out.stderr
    assert message in out.stderr


def test_a_config_is_written_only_after_a_passed_holdout_check() -> None:
    from server.tuning.write_config import holdout_failure

    row = {"family": "nominal", "tuned_no_worse_than_pid": True}
    assert holdout_failure({"holdout": {"families": [row, {**row, "family": "heavy"}]}}) is None
    failed = holdout_failure(
        {"holdout": {"families": [row, {**row, "family": "heavy", "tuned_no_worse_than_pid": False}]}}
    )
    assert failed == "on held-out seeds the tuned gains did worse than PID on heavy"
    assert holdout_failure({"holdout": None}) == "the campaign ran no held-out check"


def test_force_is_refused_without_write_config() -> None:
    import subprocess
    import sys

    from tests.paths import ROOT

    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "tune",
            "--config",
            "configs/reference.yaml",
            "--space",
            "configs/tune-reference.yaml",
            "--budget",
            "1",
            "--trials",
            "1",
            "--seed",
            "0",
            "--force",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        check=False,
    )
    assert out.returncode == 2 and "--force: only with --write-config" in out.stderr, out.stderr
