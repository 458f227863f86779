"""Bounds on writes, in-process: the gain ranges, the default queue bound of 10,000 on a real
machine, retention on a real SQLite file, and the refusal audit's budget."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from arcsync_core.controllers import PidController
from arcsync_core.errors import ParameterError
from arcsync_core.gain_ranges import GainRange
from arcsync_core.registry import CONTROLLER_NAMES, GAIN_RANGES, gain_ranges
from server.config import LoopConfig
from server.config.building import build
from server.hal.sim import SimHal
from server.loop.process import status_document
from server.loop.shared import SharedSnapshot
from server.machine.commands import Enable, QueueMove
from server.machine.machine import Machine
from server.machine.moves import MoveRequest
from server.machine.refusal import CommandRefused, Reason
from server.machine.safety import safety_limits
from server.service.audit import REFUSALS_BURST, UNAUTHORIZED_WINDOW_S, RefusalAudit
from server.service.retention import MB, RetentionPolicy, enforce
from server.service.storage import Storage
from tests.paths import shipped_configs

CONFIGS = shipped_configs()


# ---- gain ranges ------------------------------------------------------------------------
@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_shipped_config_lies_inside_the_ranges(path: Path) -> None:
    _, _, controllers = build(path)  # raises naming the gain if one is outside
    assert set(controllers) == set(CONTROLLER_NAMES)  # every registered controller


@pytest.mark.parametrize(
    ("value", "words"),
    [
        (1e308, ["above its bound 1000 V/mm"]),
        (-1.0, ["below its bound 0 V/mm"]),
        (math.nan, ["not a finite number", "[0, 1000] V/mm"]),
        (math.inf, ["not a finite number"]),
    ],
)
def test_pid_kp_outside_its_range_names_gain_axis_value_bound_and_unit(value: float, words: list[str]) -> None:
    with pytest.raises(ParameterError) as info:
        PidController([30.0, value, 30.0], [300.0] * 3, [0.3] * 3)
    message = str(info.value)
    assert message.startswith("pid.kp_v_mm[1] (axis 1): ")
    for word in words:
        assert word in message


def test_arc_gamma_1e308_is_refused_and_a_value_at_the_bound_is_not(reference_path: Path) -> None:
    _, _, controllers = build(reference_path)
    arc = controllers["arc"]
    gamma = np.array(arc.gamma)  # type: ignore[union-attr]
    gamma[2, 0] = 1e308
    with pytest.raises(
        ParameterError,
        match=r"arc\.gamma\[2\]\.theta1 \(axis 2\): 1e\+308 V·s⁴/mm³ is above its "
        r"bound 0\.01",
    ):
        dataclasses.replace(arc, gamma=gamma)
    gamma[2, 0] = 1e-2
    assert dataclasses.replace(arc, gamma=gamma).gamma[2, 0] == 1e-2


def test_the_ranges_table_is_sane_and_published() -> None:
    for kind, table in GAIN_RANGES.items():
        for name, rng in table.items():
            for r in (rng,) if isinstance(rng, GainRange) else rng:
                assert math.isfinite(r.minimum) and math.isfinite(r.maximum) and r.minimum < r.maximum, (kind, name)
                assert r.unit
        published = gain_ranges(kind)
        assert json.loads(json.dumps(published)) == published and set(published) == set(table)
    assert gain_ranges("pid")["kp_v_mm"] == {"unit": "V/mm", "min": 0.0, "max": 1000.0}
    assert gain_ranges("arc")["gamma"]["theta1"]["max"] == 1e-2
    assert "epsilon" not in gain_ranges("ac") and "epsilon" in gain_ranges("arc")


# ---- the default queue bound on a real machine -------------------------------------------
def test_the_default_bound_queues_10000_moves_refuses_the_next_and_the_status_still_fits(reference_path: Path) -> None:
    assert LoopConfig().max_queued_moves == 10_000
    cfg, scenario, controllers = build(reference_path)
    limits = safety_limits(cfg)
    assert limits.max_queued_moves == 10_000
    hal = SimHal.from_seed(scenario.plant, scenario.sample_period_s, 0, trial=0, start_mm=np.zeros(3))
    machine = Machine(hal, controllers, "arc", scenario.estimator, limits, scenario.sample_period_s)
    for _ in range(3):
        machine.cycle()
    machine.handle(Enable())
    machine.cycle()
    here = tuple(float(x) for x in machine.measured_mm)
    stand = MoveRequest(1, here, "cycloidal", 3600.0)  # an hour standing still: cheap to check
    machine.handle(QueueMove(stand))
    machine.cycle()  # it starts running: the queue is empty again
    for i in range(10_000):
        machine.handle(QueueMove(dataclasses.replace(stand, id=2 + i)))
    assert len(machine.queue) == 10_000
    with pytest.raises(CommandRefused, match=r"loop\.max_queued_moves = 10000") as info:
        machine.handle(QueueMove(dataclasses.replace(stand, id=10_002)))
    assert info.value.reason is Reason.CONFLICT and len(machine.queue) == 10_000 and machine.queue[-1].id == 10_001
    status = machine.status()
    assert status["queue_length"] == 10_000 and len(status["queue"]) == 1000
    assert len(status_document(machine)) < SharedSnapshot.SIZE - 16
    t0 = time.perf_counter()
    assert machine.identifying is None
    assert time.perf_counter() - t0 < 1e-3  # a period's budget is 1 ms; the queue is not walked


# ---- retention on a real SQLite file -----------------------------------------------------
def _fill(storage: Storage, kind: str, rows: int, finish: bool = True) -> int:
    run_id = storage.create_run(kind, {}, ["a", "b", "c", "d"])
    for _ in range(rows // 1000):
        storage.append_trace(run_id, np.ones((1000, 4)))  # 32 kB per chunk
    if finish:
        storage.finish_run(run_id, "done")
    return run_id


def test_retention_deletes_the_oldest_finished_runs_audited_and_never_a_running_one(tmp_path: Path) -> None:
    with Storage(tmp_path / "db.sqlite3") as storage:
        assert storage.space()["auto_vacuum"] == "incremental"
        old = [_fill(storage, "move", 20_000) for _ in range(4)]  # 640 kB each
        running = _fill(storage, "move", 40_000, finish=False)  # 1.28 MB, alone above the bound
        newest = _fill(storage, "move", 10_000)
        file_before = storage.space()["file_bytes"]
        deleted = enforce(storage, RetentionPolicy(retention_days=30, max_trace_mb=2.0, min_free_disk_mb=0))
        # 4 × 0.64 + 1.28 + 0.32 = 4.16 MB: three old runs leave 2.24 MB, so all four go, oldest
        # first; the newer finished run stays, and the running one is not counted as deletable.
        assert [d["run_id"] for d in deleted] == old
        assert storage.trace_bytes() <= 2.0 * MB
        assert storage.get_run(running)["n_samples"] == 40_000 and storage.get_run(newest)["n_samples"] == 10_000
        events = storage.list_events(kind="retention")
        assert [e["detail"]["run_id"] for e in events] == old
        assert all(
            e["actor"] == "retention"
            and e["detail"]["trace_bytes"] == 640_000
            and e["detail"]["trace_rows"] == 20_000
            and "max_trace_mb = 2" in e["message"]
            for e in events
        )
        assert storage.space()["file_bytes"] < file_before - 2.4 * MB  # the pages went back to the filesystem
        # A bound below the running run alone: every finished run goes, the running one stays whole.
        enforce(storage, RetentionPolicy(retention_days=30, max_trace_mb=0.1, min_free_disk_mb=0))
        assert [r["id"] for r in storage.list_runs()] == [running]
        assert storage.get_run(running)["n_samples"] == 40_000
        assert storage.delete_run(running, "test") is None


def test_retention_by_age(tmp_path: Path) -> None:
    from datetime import UTC, datetime, timedelta

    with Storage(tmp_path / "db.sqlite3") as storage:
        first = _fill(storage, "move", 1000)
        second = _fill(storage, "trip", 1000)
        later = datetime.now(tz=UTC) + timedelta(days=2)
        assert enforce(storage, RetentionPolicy(3, 1000, 0), now=later) == []
        deleted = enforce(storage, RetentionPolicy(1, 1000, 0), now=later)
        assert [d["run_id"] for d in deleted] == [first, second]
        assert "older than storage.retention_days = 1 days" in storage.list_events(kind="retention")[0]["message"]


# ---- the refusal audit's budget ----------------------------------------------------------
class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_refusals_are_written_within_a_budget_and_the_rest_counted(tmp_path: Path) -> None:
    clock = Clock()
    with Storage(tmp_path / "db.sqlite3") as storage:
        audit = RefusalAudit(storage, clock)
        for _ in range(REFUSALS_BURST + 30):
            audit.refused("queue move", "api", "moves: the machine is disabled", 409, {"x": math.nan})
        written = storage.list_events(kind="refused")
        assert len(written) == REFUSALS_BURST
        assert written[0]["detail"] == {"what": "queue move", "status": 409, "body": {"x": "nan"}}
        audit.flush()
        summary = storage.list_events(kind="refused")[-1]
        assert summary["detail"] == {"counts": {"api: queue move": 30}} and "30 more refusals" in summary["message"]


def test_unauthenticated_writes_are_one_event_per_window_without_bodies(tmp_path: Path) -> None:
    clock = Clock()
    with Storage(tmp_path / "db.sqlite3") as storage:
        audit = RefusalAudit(storage, clock)
        for i in range(500):
            audit.unauthorized("10.0.0.9", "POST", "/api/moves" if i % 2 else "/api/enable")
        events = storage.list_events(kind="refused")
        assert len(events) == 1 and events[0]["actor"] == "unauthenticated"
        audit.flush()
        assert len(storage.list_events(kind="refused")) == 1  # the window has not passed
        clock.t += UNAUTHORIZED_WINDOW_S
        audit.flush()
        events = storage.list_events(kind="refused")
        assert len(events) == 2
        assert events[1]["detail"]["counts"] == {
            "401 10.0.0.9 POST /api/moves": 250,
            "401 10.0.0.9 POST /api/enable": 249,
        }
        assert events[1]["before"] is None and events[1]["after"] is None
