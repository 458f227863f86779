"""``arcsync bench console``: watcher page loads timed in real Chromium against a real server."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from server.bench.console_load import TARGET_LIVE_MS, format_console_bench, run_console_bench


def test_two_loads_are_timed_and_the_verdict_follows_the_figures(reference_path: Path) -> None:
    figures = run_console_bench(reference_path, loads=2)
    assert figures["loads"] == 2 and len(figures["live_ms"]) == 2
    assert all(t is not None and 0 < t < 20_000 for t in figures["live_ms"]), figures["live_ms"]
    assert figures["live_ms_max"] == max(figures["live_ms"])
    assert figures["frame_failures"] == 0
    assert figures["probe"]["periods"] > 0 and 0 <= figures["host_steal_share"] <= 1
    assert figures["passed"] is (figures["live_ms_max"] <= TARGET_LIVE_MS)
    table = format_console_bench(figures)
    assert "2 watcher page loads" in table and ("passed" in table) is figures["passed"]


def test_bad_arguments_are_refused_before_a_server_starts(reference_path: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="loads: 0 must be in"):
        run_console_bench(reference_path, loads=0)
    data = yaml.safe_load(reference_path.read_text())
    data["server"]["console"]["enabled"] = False
    off = tmp_path / "off.yaml"
    off.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=r"console\.enabled is false"):
        run_console_bench(off, loads=1)
