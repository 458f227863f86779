"""``bench startup``'s verdict: a start with no answer is missing data, and the bench fails on it.

(The figures themselves are timings, read by people, not asserted.)
"""

from __future__ import annotations

from pathlib import Path

import yaml

from server.bench.startup import MODES, format_startup_bench, run_startup_bench
from tests.paths import REFERENCE


def test_a_serve_that_never_answers_fails_the_bench(tmp_path: Path) -> None:
    data = yaml.safe_load(REFERENCE.read_text())
    data["sample_period_s"] = -1.0  # refused: serve exits 2 before it listens
    config = tmp_path / "bad.yaml"
    config.write_text(yaml.safe_dump(data))
    figures = run_startup_bench(config, runs=1)
    assert figures["passed"] is False
    for mode in MODES:
        assert figures[f"{mode}_s"] is None and figures[f"{mode}_runs_s"] == [None]
    assert "FAILED" in format_startup_bench(figures)
