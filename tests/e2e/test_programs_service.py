"""Motion programs on the real server: cycles run through the queue with one per-cycle row each,
a program refused whole (and nothing moving) when one segment fails, refused on a disabled or
faulted machine, stopped at a cycle's end, aborted, ended by a trip or an e-stop with the reason,
and never resumed by a restart."""

from __future__ import annotations

import csv
import io
import itertools
from collections.abc import Iterator
from typing import Any

import pytest

from server.client import ArcsyncClient, Conflict, Ended, Invalid, Unauthorized
from tests.service_harness import TOKEN, Server, operator, rest_server, write_config

THERE = [10.0, 10.0, 10.0]
HOME = [0.0, 0.0, 0.0]
SHORT = [
    {"kind": "move", "targets_mm": THERE, "duration_s": 0.3},
    {"kind": "dwell", "duration_s": 0.05},
    {"kind": "move", "targets_mm": HOME, "duration_s": 0.3},
    {"kind": "dwell", "duration_s": 0.05},
]
CYCLE_COLUMNS = ["cycle", "max_tracking_error_mm", "max_sync_error_mm", "first_move_id", "started_tick", "ended_tick"]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with rest_server(tmp_path_factory.mktemp("programs"), sim={"fault_endpoint": True}) as srv:
        yield srv


@pytest.fixture
def arc(server: Server) -> Iterator[ArcsyncClient]:
    with operator(server, home_duration_s=0.5) as client:
        yield client


def program_moves(arc: ArcsyncClient, program_id: int) -> list[dict[str, Any]]:
    """The program's moves, oldest first."""
    found = [m for m in arc.moves(limit=1000) if (m.get("program") or {}).get("id") == program_id]
    return sorted(found, key=lambda m: int(m["id"]))


def test_a_program_runs_its_cycles_and_stores_one_row_per_cycle(arc: ArcsyncClient) -> None:
    started = arc.start_program(SHORT, cycles=5, name="short there and back")
    assert started["state"] == "running" and started["cycles"] == 5
    program = arc.wait_program(started["id"], timeout_s=120)
    assert program["state"] == "done" and program["cycles_done"] == 5
    rows = program["per_cycle"]
    assert [r["cycle"] for r in rows] == [1, 2, 3, 4, 5]
    for row in rows:
        assert 0 < row["max_tracking_error_mm"] < 0.4
        assert 0 <= row["max_sync_error_mm"] < 0.2
    moves = program_moves(arc, started["id"])
    assert len(moves) == 20 and all(m["state"] == "done" for m in moves)
    # Each cycle's row is the maximum over its own four moves.
    for row in rows:
        own = [m for m in moves if m["program"]["cycle"] == row["cycle"]]
        assert row["max_tracking_error_mm"] == max(m["metrics"]["max_tracking_error_mm"] for m in own)
        assert row["first_move_id"] == min(m["id"] for m in own)
        # Its ticks are its own moves': from its first move's start to its last move's end.
        assert row["started_tick"] == min(m["started_tick"] for m in own)
        assert row["ended_tick"] == max(m["ended_tick"] for m in own)
    for row, after in itertools.pairwise(rows):
        assert row["started_tick"] < row["ended_tick"] <= after["started_tick"], (row, after)
    # Stored in SQLite: the program's run, whose trace is the per-cycle table.
    run = arc.get_run(started["id"])
    assert run["kind"] == "program" and run["state"] == "done" and run["n_samples"] == 5
    table = list(csv.DictReader(io.StringIO(arc.trace_csv(started["id"]))))
    assert list(table[0]) == CYCLE_COLUMNS
    assert [float(r["max_sync_error_mm"]) for r in table] == [r["max_sync_error_mm"] for r in rows]
    assert arc.programs(limit=1)[0]["id"] == started["id"]
    assert arc.state()["desired_mm"] == HOME


def test_one_segment_beyond_the_soft_limit_refuses_the_whole_program_and_nothing_moves(arc: ArcsyncClient) -> None:
    moves_before, runs_before = arc.moves(limit=1), arc.runs(kind="program", limit=1)
    bad = [*SHORT[:2], {"kind": "move", "targets_mm": [120.0, 10.0, 10.0], "duration_s": 1.0}, *SHORT[2:]]
    with pytest.raises(Invalid) as refused:
        arc.start_program(bad, cycles=200)
    exc = refused.value
    assert exc.field == "segments[2].targets_mm[0]"
    assert (exc.value, exc.bound) == ("120.0", "[-5.0, 105.0] mm")
    assert arc.moves(limit=1) == moves_before
    assert arc.runs(kind="program", limit=1) == runs_before
    state = arc.state()
    assert state["state"] == "enabled" and state["queue_length"] == 0


@pytest.mark.parametrize(
    ("targets_mm", "duration_s"),
    [([50.0, 50.0, 50.0], 0.8), ([50.0, 50.0, 50.0], 0.6), ([1.0, 1.0, 1.0], 0.001)],
    ids=["infeasible", "too-fast", "too-short"],
)
def test_a_segment_gets_the_refusal_a_single_move_gets(
    arc: ArcsyncClient, targets_mm: list[float], duration_s: float
) -> None:
    with pytest.raises(Invalid) as single:
        arc.queue_move(targets_mm, duration_s=duration_s)
    segments = [SHORT[0], {"kind": "move", "targets_mm": HOME, "duration_s": 0.3}]
    segments.append({"kind": "move", "targets_mm": targets_mm, "duration_s": duration_s})
    with pytest.raises(Invalid) as refused:
        arc.start_program(segments, cycles=1)
    assert refused.value.detail == f"segments[2].{single.value.detail}"
    assert refused.value.field == "segments[2].duration_s"
    assert arc.state()["queue_length"] == 0
    assert arc.state()["state"] == "enabled"


def test_the_infeasible_refusal_names_the_shortest_duration(arc: ArcsyncClient) -> None:
    with pytest.raises(Invalid) as refused:
        arc.start_program([{"kind": "move", "targets_mm": [50.0, 50.0, 50.0], "duration_s": 0.8}])
    assert "the shortest duration_s that passes" in refused.value.detail
    assert refused.value.bound == "9 V"


def test_a_dwell_holds_where_the_segment_before_it_ends(arc: ArcsyncClient) -> None:
    # A dwell holds where the segment before it ends: at home in the first cycle, at 10 mm after.
    segments = [{"kind": "dwell", "duration_s": 0.05}, {"kind": "move", "targets_mm": THERE, "duration_s": 0.3}]
    program = arc.wait_program(arc.start_program(segments, cycles=3)["id"], timeout_s=60)
    moves = program_moves(arc, program["id"])
    dwells = [m for m in moves if m["program"]["segment"] == 0]
    assert [m["targets_mm"] for m in dwells] == [HOME, THERE, THERE]


def test_bodies_out_of_bounds_are_refused_naming_the_field(arc: ArcsyncClient) -> None:
    cases = [
        ({"segments": SHORT, "cycles": 0}, "cycles"),
        ({"segments": [], "cycles": 1}, "segments"),
        ({"segments": [{"kind": "dwell", "duration_s": 0.0}], "cycles": 1}, "segments.0.dwell.duration_s"),
        ({"segments": [{"kind": "jump", "duration_s": 1.0}], "cycles": 1}, "segments.0"),
        ({"segments": SHORT, "cycles": 2, "speed": 3}, "speed"),
    ]
    for body, field in cases:
        with pytest.raises(Invalid) as refused:
            arc.request("POST", "/api/programs", body)
        assert refused.value.field == field, refused.value.detail
    for raw in ("NaN", "Infinity", "-Infinity"):
        r = arc.http.post(
            "/api/programs",
            content=f'{{"segments": [{{"kind": "dwell", "duration_s": {raw}}}], "cycles": 1}}'.encode(),
            headers={"content-type": "application/json"},
        )
        assert r.status_code == 422, r.text
        assert r.json()["detail"].startswith("segments.0.dwell.duration_s:"), r.text
    assert arc.state()["queue_length"] == 0


def test_a_program_needs_the_token_and_an_enabled_machine(arc: ArcsyncClient, server: Server) -> None:
    with ArcsyncClient(server.url) as anonymous, pytest.raises(Unauthorized):
        anonymous.start_program(SHORT)
    arc.disable()
    server.wait_for(lambda: not arc.state()["braking"], what="at rest")
    with pytest.raises(Conflict) as disabled:
        arc.start_program(SHORT)
    assert "disabled" in disabled.value.detail
    arc.enable()
    arc.estop()
    with pytest.raises(Conflict) as stopped:
        arc.start_program(SHORT)
    assert "estop" in stopped.value.detail
    arc.reset()


def test_a_second_program_is_refused_while_one_runs(arc: ArcsyncClient) -> None:
    first = arc.start_program(SHORT, cycles=20)
    with pytest.raises(Conflict) as refused:
        arc.start_program(SHORT, cycles=1)
    assert f"program {first['id']} is running" in refused.value.detail
    arc.abort_program(first["id"])
    with pytest.raises(Ended):
        arc.wait_program(first["id"], timeout_s=30)


def test_stop_ends_the_program_at_the_end_of_its_cycle(arc: ArcsyncClient, server: Server) -> None:
    started = arc.start_program(SHORT, cycles=50)
    server.wait_for(lambda: arc.get_program(started["id"])["cycles_done"] >= 1, timeout_s=30, what="a cycle")
    arc.stop_program(started["id"])
    program = arc.wait_program(started["id"], timeout_s=60)
    assert program["state"] == "stopped"
    done = program["cycles_done"]
    assert 1 <= done < 50
    moves = program_moves(arc, started["id"])
    ran = [m for m in moves if m["program"]["cycle"] <= done]
    assert len(ran) == done * len(SHORT) and all(m["state"] == "done" for m in ran)
    # A later cycle's moves queued ahead were taken back before they started.
    later = [m for m in moves if m["program"]["cycle"] > done]
    assert all(m["state"] == "aborted" and m.get("reason") == "cancelled" and "run_id" not in m for m in later)
    state = arc.state()
    assert state["queue_length"] == 0 and state["desired_mm"] == HOME
    with pytest.raises(Conflict):
        arc.stop_program(started["id"])


def test_abort_stops_the_machine_now(arc: ArcsyncClient, server: Server) -> None:
    started = arc.start_program(SHORT, cycles=50)
    server.wait_for(lambda: arc.state()["state"] == "moving", what="moving")
    arc.abort_program(started["id"])
    with pytest.raises(Ended) as ended:
        arc.wait_program(started["id"], timeout_s=30)
    assert ended.value.state == "aborted" and "aborted by api" in ended.value.reason
    server.wait_for(lambda: arc.state()["state"] == "enabled" and arc.state()["queue_length"] == 0, what="stopped")
    assert arc.get_run(started["id"])["state"] == "aborted"


def test_an_estop_mid_program_ends_it_with_the_reason(arc: ArcsyncClient, server: Server) -> None:
    started = arc.start_program(SHORT, cycles=50)
    server.wait_for(lambda: arc.state()["state"] == "moving", what="moving")
    arc.estop()
    with pytest.raises(Ended) as ended:
        arc.wait_program(started["id"], timeout_s=30)
    assert ended.value.state == "aborted"
    assert "e-stop" in ended.value.reason or "estop" in ended.value.reason
    assert arc.state()["queue_length"] == 0
    arc.reset()


def test_a_trip_mid_program_ends_it_with_the_fault(arc: ArcsyncClient, server: Server) -> None:
    started = arc.start_program(SHORT, cycles=50)
    server.wait_for(lambda: arc.get_program(started["id"])["cycles_done"] >= 1, timeout_s=30, what="a cycle")
    server.wait_for(lambda: arc.state()["state"] == "moving", what="moving")
    arc.inject_fault("encoder_jump", axis=1, jump_mm=5.0)
    with pytest.raises(Ended) as ended:
        arc.wait_program(started["id"], timeout_s=30)
    assert ended.value.state == "aborted"
    fault = arc.state()["fault"]
    assert fault is not None and fault["code"] in ended.value.reason
    # The cycles finished before the trip are kept.
    assert ended.value.record["cycles_done"] >= 1
    assert arc.get_run(started["id"])["n_samples"] == ended.value.record["cycles_done"]
    arc.reset()


def test_a_restart_never_resumes_a_program(tmp_path_factory: pytest.TempPathFactory) -> None:
    folder = tmp_path_factory.mktemp("programs-restart")
    config = write_config(folder, server={"data_dir": "data", "console": {"enabled": False}})
    first = Server(config)
    try:
        with ArcsyncClient(first.url, TOKEN) as arc:
            first.enable()
            started = arc.start_program(SHORT, cycles=50)
            first.wait_for(lambda: arc.state()["state"] == "moving", what="moving")
        first.kill9()
    finally:
        first.stop()
    second = Server(config)
    try:
        with ArcsyncClient(second.url, TOKEN) as arc:
            program = arc.get_program(started["id"])
            assert program["state"] == "aborted"
            assert arc.get_run(started["id"])["state"] == "interrupted"
            state = arc.state()
            assert state["state"] == "disabled" and state["queue_length"] == 0
            # The earlier start's moves are still listed, every one finished: none runs again.
            moves = arc.moves()
            assert moves and all(m["state"] in ("done", "aborted") for m in moves), moves
    finally:
        second.stop()


@pytest.mark.slow  # 200 cycles of 2 s of motion: about 7 minutes
def test_two_hundred_cycles_of_the_reference_move_there_and_back_give_two_hundred_rows(
    arc: ArcsyncClient,
) -> None:
    segments = [
        {"kind": "move", "targets_mm": [30.0, 30.0, 30.0], "duration_s": 1.0},
        {"kind": "move", "targets_mm": HOME, "duration_s": 1.0},
    ]
    started = arc.start_program(segments, cycles=200)
    program = arc.wait_program(started["id"], timeout_s=1800)
    assert program["state"] == "done"
    assert [r["cycle"] for r in program["per_cycle"]] == list(range(1, 201))
    assert arc.get_run(started["id"])["n_samples"] == 200
    assert all(r["max_tracking_error_mm"] < 0.4 and r["max_sync_error_mm"] < 0.2 for r in program["per_cycle"])
