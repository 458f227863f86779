"""What the console's routes read from the running app: the write token and viser's upstream.

The API's lifespan puts the service and the console on ``app.state``; the session routes and the
viser relay read them through these two functions rather than being handed callables.
"""

from __future__ import annotations

from starlette.requests import HTTPConnection

from server.console.browsers import OperatorSockets
from server.console.console import Console
from server.console.door import ViserUpstream
from server.service.service import Service


def write_token(conn: HTTPConnection) -> str:
    """The service's write token."""
    svc: Service = conn.app.state.svc
    return svc.token


def viser_upstream(conn: HTTPConnection) -> ViserUpstream | None:
    """The running console's viser upstream (its port and the door's secret), None when it is off."""
    console: Console | None = conn.app.state.console
    return None if console is None else console.upstream


def operator_sockets(conn: HTTPConnection) -> OperatorSockets:
    """The app's registry of open operator sockets by browser (made on first use)."""
    state = conn.app.state
    registry: OperatorSockets | None = getattr(state, "operator_sockets", None)
    if registry is None:
        registry = state.operator_sockets = OperatorSockets()
    return registry
