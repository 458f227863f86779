"""The scope on the real server: a capture armed on a trace column's crossing holds the rows before
it and the crossing itself, at full rate, equal to the move's own trace on the same ticks; event
triggers (move start, trip, e-stop), repeat mode, disarm, and the arm's validation."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator

import pytest

from server.client import ArcsyncClient, Conflict, Invalid, NotFound, Unauthorized
from tests.service_harness import Server, operator, rest_server

LEVEL_MM = 0.010  # 10 µm
PRE_S = 0.05
DT_S = 0.001  # the reference config's period


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with rest_server(tmp_path_factory.mktemp("scope"), sim={"fault_endpoint": True}) as srv:
        yield srv


@pytest.fixture
def arc(server: Server) -> Iterator[ArcsyncClient]:
    with operator(server, home_duration_s=1.0) as client:
        client.disarm_scope()
        yield client
        client.disarm_scope()


def rows_by_tick(text: str) -> tuple[list[str], dict[int, list[str]]]:
    reader = csv.reader(io.StringIO(text))
    header = next(reader)
    tick = header.index("tick")
    return header, {int(float(row[tick])): row for row in reader}


def test_a_capture_on_the_tracking_error_rising_through_10_um_holds_50_ms_before_and_the_crossing(
    arc: ArcsyncClient,
) -> None:
    armed = arc.arm_scope("tracking_error_mm_0", LEVEL_MM, edge="rising", pre_trigger_s=PRE_S, post_trigger_s=0.1)
    assert armed["state"] == "armed"
    move = arc.move([30.0, 30.0, 30.0], duration_s=1.0)  # the reference move
    capture = arc.wait_capture(timeout_s=10)
    assert capture["kind"] == "capture" and capture["state"] == "done"
    trigger = capture["params"]["trigger"]
    tick = int(trigger["tick"])
    summary = capture["metrics"]
    assert summary["complete"] is True
    assert summary["pre_trigger_rows"] == round(PRE_S / DT_S)
    assert summary["post_trigger_rows"] == round(0.1 / DT_S)

    header, rows = rows_by_tick(arc.capture_csv(capture["id"]))
    col = header.index("tracking_error_mm_0")
    # Every period of the 50 ms before the crossing, the crossing, and after: full rate, no gap.
    assert sorted(rows) == list(range(tick - 50, tick + 101))
    assert float(rows[tick - 1][col]) < LEVEL_MM <= float(rows[tick][col])
    assert trigger["value"] == float(rows[tick][col])

    # The same ticks in the move's own run: the same rows, to the character.
    run_header, run_rows = rows_by_tick(arc.trace_csv(move["run_id"]))
    assert run_header == header
    shared = [t for t in rows if t in run_rows]
    assert tick in shared and tick - 1 in shared
    assert len(shared) >= 100
    for t in shared:
        assert rows[t] == run_rows[t], t
    # Single mode: one capture, then idle.
    assert arc.scope()["state"] == "idle"
    assert arc.captures(limit=1)[0]["id"] == capture["id"]
    assert arc.request("GET", f"/api/captures/{capture['id']}/csv").text == arc.capture_csv(capture["id"])


def test_a_move_start_trigger_is_the_move_s_first_tick(arc: ArcsyncClient) -> None:
    arc.arm_scope(trigger="move_start", pre_trigger_s=0.02, post_trigger_s=0.03)
    move = arc.move([5.0, 5.0, 5.0], duration_s=0.3)
    capture = arc.wait_capture(timeout_s=10)
    assert capture["params"]["trigger"]["event"] == "move_start"
    assert capture["params"]["trigger"]["id"] == move["id"]
    assert capture["params"]["trigger"]["tick"] == move["started_tick"]
    header, rows = rows_by_tick(arc.capture_csv(capture["id"]))
    tick = move["started_tick"]
    assert sorted(rows) == list(range(tick - 20, tick + 31))
    move_id = header.index("move_id")
    assert float(rows[tick - 1][move_id]) == -1.0 and float(rows[tick][move_id]) == move["id"]


def test_trip_and_estop_triggers_capture_what_came_before(arc: ArcsyncClient, server: Server) -> None:
    arc.arm_scope(trigger="trip", pre_trigger_s=0.1, post_trigger_s=0.05)
    arc.queue_move([20.0, 20.0, 20.0], duration_s=1.0)
    server.wait_for(lambda: arc.state()["state"] == "moving", what="moving")
    arc.inject_fault("encoder_jump", axis=2, jump_mm=5.0)
    capture = arc.wait_capture(timeout_s=10)
    trigger = capture["params"]["trigger"]
    assert trigger["event"] == "trip" and trigger["code"] == arc.state()["fault"]["code"]
    assert capture["metrics"]["pre_trigger_rows"] == 100
    arc.reset()
    server.enable()

    arc.arm_scope(trigger="estop", pre_trigger_s=0.05, post_trigger_s=0.05)
    arc.estop()
    capture = arc.wait_capture(timeout_s=10)
    assert capture["params"]["trigger"]["event"] == "estop"
    _, rows = rows_by_tick(arc.capture_csv(capture["id"]))
    tick = int(capture["params"]["trigger"]["tick"])
    assert sorted(rows) == list(range(tick - 50, tick + 51))
    arc.reset()


def test_repeat_mode_captures_every_crossing_on_its_edge(arc: ArcsyncClient) -> None:
    arc.arm_scope("desired_mm_0", 5.0, edge="rising", pre_trigger_s=0.01, post_trigger_s=0.01, mode="repeat")
    for target in (10.0, 0.0, 10.0, 0.0):
        arc.move([target] * 3, duration_s=0.3)
    state = arc.scope()
    assert state["state"] == "armed" and len(state["captures"]) == 2
    for capture_id in state["captures"]:
        header, rows = rows_by_tick(arc.capture_csv(capture_id))
        tick = int(arc.get_capture(capture_id)["params"]["trigger"]["tick"])
        col = header.index("desired_mm_0")
        assert float(rows[tick - 1][col]) < 5.0 <= float(rows[tick][col])
    arc.arm_scope("desired_mm_0", 5.0, edge="either", pre_trigger_s=0.01, post_trigger_s=0.01, mode="repeat")
    for target in (10.0, 0.0):
        arc.move([target] * 3, duration_s=0.3)
    assert len(arc.scope()["captures"]) == 2


def test_a_disarmed_scope_captures_nothing(arc: ArcsyncClient) -> None:
    arc.arm_scope("desired_mm_0", 2.0)
    assert arc.disarm_scope()["state"] == "idle"
    before = arc.captures(limit=1)
    arc.move([4.0, 4.0, 4.0], duration_s=0.3)
    assert arc.captures(limit=1) == before
    assert arc.scope()["state"] == "idle"


def test_an_arm_out_of_its_bounds_is_refused_naming_the_field_and_nothing_is_armed(
    arc: ArcsyncClient, server: Server
) -> None:
    cases = [
        ({"channel": "tracking_error_um_0", "level": 0.01}, "channel"),
        ({"channel": "tracking_error_mm_0", "level": 0.01, "pre_trigger_s": 3.0}, "pre_trigger_s"),
        ({"channel": "tracking_error_mm_0", "level": 0.01, "post_trigger_s": -1.0}, "post_trigger_s"),
        ({"channel": "tracking_error_mm_0", "level": 0.01, "edge": "up"}, "edge"),
        ({"channel": "tracking_error_mm_0"}, "level"),
        ({"level": 0.01}, "channel"),
        ({"trigger": "trip", "channel": "tracking_error_mm_0"}, "channel"),
        ({"channel": "tracking_error_mm_0", "level": 0.01, "holdoff_s": 1}, "holdoff_s"),
    ]
    for body, field in cases:
        with pytest.raises(Invalid) as refused:
            arc.request("POST", "/api/scope", body)
        assert refused.value.field == field, refused.value.detail
    for raw in ("NaN", "Infinity"):
        r = arc.http.post(
            "/api/scope",
            content=f'{{"channel": "tracking_error_mm_0", "level": {raw}}}'.encode(),
            headers={"content-type": "application/json"},
        )
        assert r.status_code == 422 and r.json()["detail"].startswith("level:"), r.text
    with pytest.raises(Invalid) as bound:
        arc.arm_scope("tracking_error_mm_0", 0.01, pre_trigger_s=2.5)
    assert bound.value.bound == "2"
    assert arc.scope()["state"] == "idle"
    with ArcsyncClient(server.url) as anonymous:
        with pytest.raises(Unauthorized):
            anonymous.arm_scope("tracking_error_mm_0", 0.01)
        with pytest.raises(Unauthorized):
            anonymous.disarm_scope()
        assert anonymous.scope()["state"] == "idle"
    with pytest.raises(NotFound):
        arc.get_capture(10**9)
    move = arc.move([1.0, 1.0, 1.0], duration_s=0.2)
    with pytest.raises(NotFound):
        arc.get_capture(move["run_id"])  # a move's run is not a capture


def test_arming_is_refused_while_a_capture_is_collected(arc: ArcsyncClient, server: Server) -> None:
    arc.arm_scope(trigger="move_start", pre_trigger_s=0.01, post_trigger_s=5.0)
    arc.queue_move([3.0, 3.0, 3.0], duration_s=0.3)
    server.wait_for(lambda: arc.scope()["state"] == "capturing", what="capturing")
    with pytest.raises(Conflict):
        arc.arm_scope("desired_mm_0", 1.0)
    dropped = arc.disarm_scope()
    assert dropped["state"] == "idle" and dropped["dropped_trigger_tick"] is not None
