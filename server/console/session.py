"""The console's session: the write token, asked once in the browser and kept in a cookie.

The cookie carries the token itself (there is one token, and it is the credential), marked
``HttpOnly`` (no script reads it) and ``SameSite=Strict`` (no other site's page sends it).  It
admits the browser to the viser console behind ``/viser/``.  REST writes accept it too, but
only with the ``X-Arcsync-Console`` header: a form on another site cannot set a custom header,
so a cross-site request cannot borrow the cookie to move the machine.
"""

from __future__ import annotations

import hmac

from fastapi import APIRouter, HTTPException, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from starlette.requests import HTTPConnection

from server.console.browsers import BROWSER_COOKIE, new_browser_id
from server.console.state import operator_sockets, write_token

COOKIE = "arcsync_token"
CONSOLE_HEADER = "x-arcsync-console"
COOKIE_MAX_AGE_S = 12 * 3600
"""The cookie lasts one shift [s]; the operator gives the token again after that."""


class SessionCreate(BaseModel):
    """``POST /api/session``: the write token, as printed at first start or set in ARCSYNC_TOKEN."""

    model_config = ConfigDict(extra="forbid")
    token: str = Field(min_length=1, max_length=512)


def cookie_matches(expected: str, conn: HTTPConnection) -> bool:
    """Whether a request or WebSocket carries the token in the session cookie (constant-time)."""
    given = conn.cookies.get(COOKIE)
    return given is not None and hmac.compare_digest(given.encode(), expected.encode())


def console_write_allowed(expected: str, request: Request) -> bool:
    """A REST write from the console page: the cookie, and the header no other site can set."""
    return request.headers.get(CONSOLE_HEADER) == "1" and cookie_matches(expected, request)


router = APIRouter()
"""``/api/session``: give the token (sets the cookie), ask whether it is set, forget it."""


@router.post("/api/session", status_code=204, summary="give the write token; the console keeps it in a cookie")
def create_session(body: SessionCreate, request: Request, response: Response) -> None:
    if not hmac.compare_digest(body.token.encode(), write_token(request).encode()):
        raise HTTPException(401, "token: that is not the write token of this server")
    response.set_cookie(
        COOKIE,
        body.token,
        max_age=COOKIE_MAX_AGE_S,
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https",
        path="/",
    )
    if not request.cookies.get(BROWSER_COOKIE):
        # This browser's own id (no credential: it only names the browser whose consoles Lock drops).
        response.set_cookie(
            BROWSER_COOKIE,
            new_browser_id(),
            max_age=COOKIE_MAX_AGE_S,
            httponly=True,
            samesite="strict",
            secure=request.url.scheme == "https",
            path="/",
        )


@router.get("/api/session", summary="whether this browser holds the write token")
def get_session(request: Request) -> dict[str, bool]:
    return {"authenticated": cookie_matches(write_token(request), request)}


@router.delete("/api/session", status_code=204, summary="forget the token in this browser")
async def delete_session(request: Request, response: Response) -> None:
    # Async: the operator sockets' lock events belong to the event loop the relay runs on.
    response.delete_cookie(COOKIE, path="/", httponly=True, samesite="strict")
    browser_id = request.cookies.get(BROWSER_COOKIE)
    if browser_id:
        operator_sockets(request).lock(browser_id)  # every tab of this browser becomes a watcher
