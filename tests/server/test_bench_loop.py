"""``arcsync bench loop``: its three measurements on the real loop process, their keys and verdicts
(behaviour only: the figures' sizes are the benchmark's business, not a test's)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from arcsync_core.errors import ParameterError
from server.bench.loop import format_loop_bench, run_loop_bench
from tests.paths import ROOT

CONFIG = ROOT / "configs" / "reference.yaml"
FIGURES = ("busy_us", "compute_us", "outside_us", "hal_us")


@pytest.fixture(scope="module")
def result() -> dict[str, Any]:
    return run_loop_bench(CONFIG, seconds=0.5, periods=300)


def test_every_measurement_has_its_figures(result: dict[str, Any]) -> None:
    assert result["machine"]["periods"] == 300
    assert result["machine_paced"]["periods"] == 500  # the loop process's 0.5 s at 1 kHz
    assert result["loop_process"]["periods"] > 0 and result["loop_process"]["rows_lost"] == 0
    for part in ("machine", "machine_paced", "loop_process"):
        for key in FIGURES:
            f = result[part][key]
            assert all(math.isfinite(f[q]) for q in ("p50", "p99", "p999", "max")), (part, key, f)
            assert f["p50"] <= f["p99"] <= f["p999"] <= f["max"], (part, key, f)


def test_the_verdicts_follow_the_figures(result: dict[str, Any]) -> None:
    targets, loop, paced = result["targets"], result["loop_process"], result["machine_paced"]
    assert result["verdicts"]["p99_busy_us"] == (loop["busy_us"]["p99"] <= targets["p99_busy_us"])
    assert result["verdicts"]["p99_compute_us"] == (loop["compute_us"]["p99"] <= targets["p99_compute_us"])
    assert result["verdicts"]["data_complete"] is True
    assert result["paced_over_target"] == {
        "p99_busy_us": paced["busy_us"]["p99"] > targets["p99_busy_us"],
        "p99_compute_us": paced["compute_us"]["p99"] > targets["p99_compute_us"],
    }
    assert result["passed"] == all(result["verdicts"].values())
    text = format_loop_bench(result)
    assert "paced at the loop's rate by spinning" in text
    assert ("all targets met" in text) == result["passed"]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"seconds": math.nan}, "seconds: nan must be a finite number > 0"),
        ({"seconds": -1.0}, "seconds: -1.0 must be a finite number > 0"),
        ({"periods": 0}, "periods: 0 must be >= 1"),
    ],
)
def test_bad_arguments_are_refused_by_name(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        run_loop_bench(CONFIG, **kwargs)
