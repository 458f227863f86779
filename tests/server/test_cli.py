"""The arcsync command line, run as a user runs it (a real subprocess)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from arcsync_core.registry import CONTROLLER_NAMES
from tests.paths import REFERENCE, ROOT

REF = str(REFERENCE)
KEYS = {
    "controller",
    "trials",
    "seed",
    "max_tracking_error_mm",
    "max_sync_error_mm",
    "rms_tracking_error_mm",
    "rms_sync_error_mm",
    "max_final_error_mm",
    "peak_command_v",
    "saturation_fraction",
    "estimates_in_bounds",
}


def arcsync(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=300, check=False
    )


def test_json_has_the_promised_keys() -> None:
    out = arcsync("simulate", "--config", REF, "--controller", "arc", "--trials", "3", "--seed", "7", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert set(data) >= KEYS
    assert data["controller"] == "arc" and data["trials"] == 3 and data["seed"] == 7
    assert data["estimates_in_bounds"] is True


def test_compare_runs_all_three_on_the_same_trials(tmp_path: Path) -> None:
    out = arcsync("simulate", "--config", REF, "--compare", "--trials", "2", "--json", "--plots", str(tmp_path))
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert set(data) == set(CONTROLLER_NAMES)  # every registered controller
    for name, figures in data.items():
        assert set(figures) >= KEYS and figures["controller"] == name
    assert data["pid"]["estimates_in_bounds"] is None
    assert (tmp_path / "arc_estimates.png").stat().st_size > 1000


def test_table_without_json() -> None:
    out = arcsync("simulate", "--config", REF, "--trials", "2")
    assert out.returncode == 0, out.stderr
    assert "max tracking error [mm]" in out.stdout and "arc" in out.stdout


def test_workers_change_nothing_but_the_time() -> None:
    one = json.loads(arcsync("simulate", "--config", REF, "--trials", "4", "--workers", "1", "--json").stdout)
    every = json.loads(arcsync("simulate", "--config", REF, "--trials", "4", "--json").stdout)
    assert one == every


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--trials", "0"], "--trials: 0 must be in [1, 100000]"),
        (["--trials", "many"], "--trials: 'many' is not an integer"),
        (["--seed", "-1"], "--seed: -1 must be in"),
        (["--workers", "0"], "--workers: 0 must be in [1, "),
        (["--workers", "999"], "--workers: 999 must be in [1, "),
        (["--controller", "lqr"], "invalid choice: 'lqr'"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_flags_exit_2_with_a_message(args: list[str], message: str) -> None:
    out = arcsync("simulate", "--config", REF, *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert out.stdout == ""


def test_bad_config_exits_2_naming_the_path(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(Path(REF).read_text().replace("sample_period_s: 0.001", "sample_period_s: -1"))
    out = arcsync("simulate", "--config", str(bad), "--trials", "1")
    assert out.returncode == 2
    assert "sample_period_s: -1" in out.stderr and "greater than 0" in out.stderr


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("nan", "--seconds: nan must be in [1, 3600]"),
        ("inf", "--seconds: inf must be in"),
        ("0", "--seconds: 0.0 must be in"),
        ("soon", "--seconds: 'soon' is not a number"),
    ],
)
def test_bench_seconds_is_refused_before_any_server_starts(value: str, message: str) -> None:
    out = arcsync("bench", "service", "--seconds", value)
    assert out.returncode == 2
    assert message in out.stderr


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("1,x", "'1,x' must be comma-separated integers"),
        ("-1", "must list 1 to 20 distinct seeds >= 0"),
        ("3,3", "must list 1 to 20 distinct seeds"),
        (",".join(map(str, range(21))), "1 to 20 distinct"),
    ],
)
def test_bench_identify_seeds_are_refused_before_any_server_starts(value: str, message: str) -> None:
    out = arcsync("bench", "identify", f"--seeds={value}")
    assert out.returncode == 2
    assert message in out.stderr


def test_a_weak_token_is_refused_in_one_line_before_serve_starts_anything(tmp_path: Path) -> None:
    env = {**os.environ, "ARCSYNC_TOKEN": "short"}
    t0 = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-m", "server.cli", "serve", "--config", REF, "--port", "0"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
        check=False,
        env=env,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == "arcsync: error: ARCSYNC_TOKEN: a token of 5 characters is too short (at least 16)"
    assert time.monotonic() - t0 < 20  # (it took ~40 s, after the loop and the web stack had started)
