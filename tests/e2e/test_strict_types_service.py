"""Every write endpoint takes numbers as numbers and booleans as booleans, nothing else.

The endpoints and their bodies come from the server's own OpenAPI document, so an endpoint
added later is covered without a line here.  Each field of each body is sent alone with values
of the wrong JSON type (a string for a number, a boolean for a number, a number for a boolean
or a string, and the same inside arrays); every one must be refused 422 with the field named and
the type it got, and nothing may change: no move queued, no gain, no state, no position.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import pytest

from tests.service_harness import AUTH, Server, write_config

WRITE_METHODS = ("post", "put", "patch")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = Server(
        write_config(
            tmp_path_factory.mktemp("strict"), server={"console": {"enabled": False}}, sim={"fault_endpoint": True}
        )
    )
    try:
        yield srv
    finally:
        srv.stop()


def _resolve(schema: dict[str, Any], spec: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        schema = spec["components"]["schemas"][name]
    return schema


def _types(schema: dict[str, Any], spec: dict[str, Any]) -> set[str]:
    """The JSON types a (resolved) schema admits, through anyOf/oneOf."""
    schema = _resolve(schema, spec)
    if "anyOf" in schema or "oneOf" in schema:
        return set().union(*(_types(s, spec) for s in schema.get("anyOf", schema.get("oneOf", []))))
    if "const" in schema or "enum" in schema:
        values = [schema["const"]] if "const" in schema else schema["enum"]
        return {"string" if isinstance(v, str) else "number" for v in values}
    kind = schema.get("type")
    return {kind} if isinstance(kind, str) else set(kind or [])


WRONG: dict[str, list[Any]] = {
    "number": ["5", True],
    "integer": ["5", True, 2.5],
    "boolean": ["yes", 1, "true"],
    "string": [5, False],
}


def _wrong_values(schema: dict[str, Any], spec: dict[str, Any]) -> list[Any]:
    """Values of a JSON type the field does not admit (for an array of numbers: one inside it)."""
    schema = _resolve(schema, spec)
    admitted = _types(schema, spec)
    wrong = [v for kind in admitted for v in WRONG.get(kind, []) if _json_kind(v) not in admitted]
    items = next(
        (_resolve(s, spec).get("items") for s in [schema, *schema.get("anyOf", [])] if "items" in _resolve(s, spec)),
        None,
    )
    if items is not None and _types(items, spec) & {"number", "integer"}:
        wrong += [["20", True, "2e1"]]
    return wrong


def _json_kind(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, str):
        return "string"
    return "array"


def _write_bodies(spec: dict[str, Any]) -> list[tuple[str, str, str, dict[str, Any]]]:
    """(method, path, field, the field's schema) for every field of every write endpoint's JSON body."""
    found = []
    for path, item in spec["paths"].items():
        for method in WRITE_METHODS:
            operation = item.get(method)
            body = (operation or {}).get("requestBody", {}).get("content", {}).get("application/json")
            if body is None:
                continue
            schema = _resolve(body["schema"], spec)
            for option in schema.get("anyOf", [schema]):
                for field, field_schema in _resolve(option, spec).get("properties", {}).items():
                    found.append((method, path, field, field_schema))
    return found


def _snapshot(server: Server) -> dict[str, Any]:
    state = server.state()
    return {
        "state": state["state"],
        "positions": state["positions_mm"],
        "moves": len(server.get("/api/moves").json()),
        "gains": server.get("/api/gains").json()["gains"],
    }


def test_every_write_endpoint_refuses_every_wrongly_typed_field(server: Server) -> None:
    spec = server.get("/openapi.json").json()
    cases = _write_bodies(spec)
    paths = {path for _m, path, _f, _s in cases}
    assert {"/api/moves", "/api/jog", "/api/identify", "/api/gains"} <= paths, paths  # the issue's own cases
    server.enable()
    before = _snapshot(server)
    misses = []
    tried = 0
    for method, path, field, schema in cases:
        url = re.sub(r"\{[^}]+\}", "1", path)  # a path id: the body is refused before it is looked up
        for wrong in _wrong_values(schema, spec):
            tried += 1
            answer = server.http.request(method.upper(), url, json={field: wrong}, headers=AUTH)
            detail = (
                str(answer.json().get("detail", ""))
                if answer.headers.get("content-type", "").startswith("application/json")
                else answer.text
            )
            if answer.status_code != 422 or field not in detail or "(got " not in detail:
                misses.append(
                    f"{method.upper()} {path} {{{field!r}: {wrong!r}}} -> {answer.status_code} {detail[:200]}"
                )
    assert tried > 40, tried
    assert not misses, "\n".join(misses)
    assert _snapshot(server) == before


def test_the_issues_cases_are_refused_by_name(server: Server) -> None:
    server.enable()
    before = _snapshot(server)
    jog = server.post("/api/jog", {"direction": True, "speed_mm_s": "5", "hold_s": 0.3})
    assert jog.status_code == 422
    assert "direction: True: Input should be a valid integer (got boolean)" in jog.json()["detail"]
    assert "speed_mm_s: '5': Input should be a valid number (got string)" in jog.json()["detail"]
    move = server.post("/api/moves", {"targets_mm": ["20", True, "2e1"], "duration_s": 1.0})
    assert move.status_code == 422 and "targets_mm.1: True" in move.json()["detail"]
    identify = server.post("/api/identify", {"apply": "yes"})
    assert identify.status_code == 422 and "apply: 'yes': Input should be a valid boolean" in identify.json()["detail"]
    huge = server.post("/api/sim/faults", {"kind": "encoder_jump", "axis": 0, "jump_mm": 1e308})
    assert huge.status_code == 422 and "jump_mm: 1e+308: Input should be less than or equal to 1000" in huge.text
    broken = server.http.post(
        "/api/moves", content=b'{"targets_mm": [1, 2', headers={**AUTH, "content-type": "application/json"}
    )
    assert broken.status_code == 422 and broken.json()["detail"].startswith("body: not valid JSON at character "), (
        broken.text
    )
    assert _snapshot(server) == before
    # And the right types still work: an integer is a valid number.
    ok = server.post("/api/moves", {"targets_mm": [1, 2, 3], "duration_s": 1})
    assert ok.status_code == 202, ok.text
    server.wait_move(int(ok.json()["id"]))
