"""Who a request comes from is the socket's peer, never what a header claims; and a token never
travels in a query string (refused, and kept out of the access log).

Through both doors (the state server on the public port, uvicorn alone), and once with the proxy
listed in ``server.trusted_proxies``, where the forwarded address is believed: the same request,
so the default's refusal to believe it is not a header the test forgot to send.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.service_harness import TOKEN, Server, write_config

SPOOFED = "6.6.6.6"
DOORS = {"state server": (), "uvicorn alone": ("--no-state-server",)}


def _server(folder: Path, extra_args: tuple[str, ...], **server: object) -> Server:
    return Server(
        write_config(folder, server={"data_dir": "data", "console": {"enabled": False}, **server}),
        extra_args=extra_args,
    )


@pytest.fixture(scope="module", params=list(DOORS))
def server(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    srv = _server(tmp_path_factory.mktemp("address"), DOORS[request.param])
    try:
        yield srv
    finally:
        srv.stop()


def _events_text(srv: Server) -> str:
    return str(srv.get("/api/events", params={"limit": 10000}).json())


def test_a_spoofed_forwarded_for_never_reaches_the_audit_log(server: Server) -> None:
    headers = {"X-Forwarded-For": SPOOFED, "X-Real-IP": SPOOFED, "Forwarded": f"for={SPOOFED}"}
    assert server.http.post("/api/estop", headers=headers).status_code == 200
    assert server.http.post("/api/enable", headers=headers).status_code == 401
    assert server.post("/api/reset").status_code == 200
    text = _events_text(server)
    assert "anonymous (127.0.0.1:" in text  # the e-stop is audited, with the socket's peer
    assert SPOOFED not in text and SPOOFED not in server.read_log()


def test_a_token_in_a_query_string_is_refused_and_never_logged(server: Server) -> None:
    for path in ("/api/state", "/api/moves", "/api/enable"):
        answer = server.http.request(
            "POST" if path == "/api/enable" else "GET", path, params={"token": TOKEN}, headers={}
        )
        assert answer.status_code == 400, (path, answer.text)
        assert "query: token: tokens are never accepted in a query string" in answer.json()["detail"]
    answer = server.http.get("/api/moves", params={"access_token": TOKEN, "limit": 1})
    assert answer.status_code == 400
    assert server.state()["state"] != "enabled"
    assert TOKEN not in server.read_log()
    assert "token=***" in server.read_log()  # logged, with the value redacted


def test_a_listed_proxy_is_believed(tmp_path: Path) -> None:
    srv = _server(tmp_path, (), trusted_proxies=["127.0.0.1"])
    try:
        assert srv.http.post("/api/estop", headers={"X-Forwarded-For": SPOOFED}).status_code == 200
        assert f"anonymous ({SPOOFED}:" in _events_text(srv)
    finally:
        srv.stop()


def test_a_bad_proxy_address_is_refused_by_name(tmp_path: Path) -> None:
    from server.config import load_config

    config = write_config(tmp_path, server={"trusted_proxies": ["10.0.0.0/8", "not-an-address"]})
    with pytest.raises(Exception, match=r"server\.trusted_proxies\[1\]: 'not-an-address'.* is not an IP address"):
        load_config(config)


def test_the_query_token_guard_reads_only_token_names() -> None:
    from server.api.http_wire import token_param
    from server.api.query_tokens import redact_query

    assert token_param("limit=5&token=abc") == "token"
    assert token_param("Access_Token=x") == "Access_Token"
    assert token_param("limit=5&order=desc") is None
    assert redact_query("/api/moves?limit=5&token=abc") == "/api/moves?limit=5&token=***"
    assert redact_query("/api/moves") == "/api/moves"
