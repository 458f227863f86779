"""The Python client (``server.client``) against the real server: moves waited for, refusals raised
with the server's field, value and bound, a stopped move raising with its reason, a wait that
gives up, identification followed to its end, reads without a token."""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.client import ArcsyncClient, Conflict, Ended, Invalid, NotFound, Unauthorized, WaitTimeout
from tests.paths import ROOT
from tests.service_harness import Server, operator, rest_server


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with rest_server(tmp_path_factory.mktemp("client")) as srv:
        yield srv


@pytest.fixture
def arc(server: Server) -> Iterator[ArcsyncClient]:
    with operator(server) as client:
        yield client


def test_a_move_is_queued_waited_for_and_its_run_read(arc: ArcsyncClient) -> None:
    start = arc.state()["positions_mm"]
    target = [round(p + 10.0, 6) for p in start]
    move = arc.move(target, duration_s=0.5)
    assert move["state"] == "done"
    assert move["metrics"]["max_tracking_error_mm"] < 0.4
    assert arc.get_move(move["id"])["state"] == "done"
    run = arc.get_run(move["run_id"])
    assert run["kind"] == "move" and run["state"] == "done"
    csv = arc.trace_csv(move["run_id"]).splitlines()
    assert "tick" in csv[0].split(",")
    assert len(csv) - 1 == run["n_samples"]
    assert arc.runs(kind="move", limit=1)[0]["id"] == move["run_id"]
    assert any(e["message"] == f"queue move {move['id']}" for e in arc.events(limit=10000))


def test_a_target_beyond_the_soft_limit_raises_with_field_value_and_bound_and_nothing_moves(
    arc: ArcsyncClient,
) -> None:
    before = arc.moves(limit=1)
    with pytest.raises(Invalid) as refused:
        arc.queue_move([120.0, 30.0, 30.0], duration_s=1.0)
    exc = refused.value
    assert exc.status == 422
    assert exc.field == "targets_mm[0]"
    assert exc.value == "120.0"
    assert exc.bound == "[-5.0, 105.0] mm"
    assert "outside the soft limits" in exc.detail
    assert arc.moves(limit=1) == before
    assert arc.state()["state"] == "enabled"


def test_a_body_out_of_its_schema_bounds_names_the_bound(arc: ArcsyncClient) -> None:
    with pytest.raises(Invalid) as refused:
        arc.queue_move([1.0, 1.0, 1.0], duration_s=0.0)
    assert (refused.value.field, refused.value.value, refused.value.bound) == ("duration_s", "0.0", "0")
    with pytest.raises(Invalid) as listed:
        arc.moves(limit=5000)
    assert (listed.value.field, listed.value.bound) == ("limit", "1000")


def test_a_gain_out_of_its_range_names_the_range(arc: ArcsyncClient) -> None:
    gains = arc.gains()
    name = next(iter(gains["ranges"]))
    top = gains["ranges"][name]["max"]
    with pytest.raises(Invalid) as refused:
        arc.set_gains({name: [top * 10, top * 10, top * 10]})
    assert refused.value.field is not None and name in refused.value.field
    assert refused.value.bound is not None and f"{top:g}" in refused.value.bound
    assert arc.gains()["gains"][name] == gains["gains"][name]


def test_a_stopped_move_raises_with_its_reason_instead_of_waiting(arc: ArcsyncClient) -> None:
    start = arc.state()["positions_mm"]
    queued = arc.queue_move([round(p + 20.0, 6) for p in start], duration_s=4.0)
    with pytest.raises(WaitTimeout) as late:
        arc.wait_move(queued["id"], timeout_s=0.3)
    assert late.value.record is not None and late.value.record["state"] in ("queued", "running")
    arc.stop()
    with pytest.raises(Ended) as ended:
        arc.wait_move(queued["id"], timeout_s=30.0)
    assert ended.value.state == "aborted"
    assert ended.value.reason and ended.value.reason != "aborted"
    assert ended.value.record["id"] == queued["id"]


def test_motion_on_a_disabled_machine_raises_conflict(arc: ArcsyncClient, server: Server) -> None:
    arc.disable()
    server.wait_for(lambda: not arc.state()["braking"], what="at rest")
    with pytest.raises(Conflict) as refused:
        arc.queue_move([1.0, 1.0, 1.0], duration_s=1.0)
    assert refused.value.field == "moves"
    assert "disabled" in refused.value.detail


def test_without_the_token_reads_and_stop_work_and_writes_raise(server: Server) -> None:
    with ArcsyncClient(server.url) as watcher:
        assert watcher.state()["state"] in ("enabled", "disabled", "moving")
        assert watcher.health()["ok"] is True
        assert "arcsync" in watcher.metrics_text()
        assert watcher.stop()["state"]
        with pytest.raises(Unauthorized) as refused:
            watcher.enable()
        assert refused.value.status == 401
        with pytest.raises(NotFound):
            watcher.get_move(10**9)


def test_an_identification_stopped_midway_raises_ended_with_its_message(arc: ArcsyncClient, server: Server) -> None:
    session = arc.identify(n_strokes=2)
    server.wait_for(
        lambda: arc.get_identification(session["id"])["state"] in ("positioning", "exciting"), what="under way"
    )
    arc.stop()
    with pytest.raises(Ended) as ended:
        arc.wait_identification(session["id"], timeout_s=60.0)
    assert ended.value.state == "aborted"
    assert "nothing was applied" in ended.value.reason


def test_the_client_imports_nothing_of_the_server_but_itself() -> None:
    allowed = set(sys.stdlib_module_names) | {"httpx", "websockets", "server.client", "__future__"}
    for path in sorted((ROOT / "server" / "client").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            for name in names:
                top = name.split(".")[0]
                assert top in allowed or name.startswith("server.client"), f"{Path(path).name} imports {name}"
