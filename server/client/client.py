"""A typed Python client for arcsync's REST API (httpx), one method per endpoint.

Every method answers the server's JSON as plain dicts and lists (the shapes are the API's, in
its OpenAPI document at ``/docs``) and raises :class:`~server.client.errors.Refused` (or the
subclass of its status) when the server refuses, carrying the field, the value and the bound it
named.  Writes send the token; reads and ``stop``/``estop`` work without one.

The ``wait_*`` helpers poll until what they follow has ended, and raise
:class:`~server.client.errors.Ended` with the server's reason when it ended without success (a
move aborted by a stop, a trip or an e-stop; an identification with no fit), or
:class:`~server.client.errors.WaitTimeout` after ``timeout_s``: a script never waits forever.

Not here: the browser's session cookie (``/api/session``) and the console's relay (``/viser``),
which are the console page's; the telemetry WebSocket is :meth:`ArcsyncClient.telemetry_stream`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import httpx

from server.client.errors import REFUSALS, Ended, Refused, WaitTimeout

Json = dict[str, Any]
Profile = Literal["cycloidal", "trapezoidal", "scurve"]
MOVE_FINAL = frozenset({"done", "aborted", "failed"})
"""States a move does not leave."""
IDENTIFY_FINAL = frozenset({"done", "aborted", "failed"})
"""States an identification does not leave."""
PROGRAM_FINAL = frozenset({"done", "stopped", "aborted", "failed"})
"""States a program does not leave (``stopped``: ended at a cycle's end as asked)."""
DEFAULT_POLL_S = 0.05
"""How often a wait helper asks [s]: a move's state moves on the recorder's 0.1 s drain."""


def _three(name: str, values: Sequence[float] | None) -> list[float] | None:
    """A per-axis value as the API takes it, checked for length here (the server checks the rest)."""
    if values is None:
        return None
    out = [float(v) for v in values]
    if len(out) != 3:
        raise ValueError(f"{name}: expected 3 values (one per axis), got {len(out)}")
    return out


def _drop_none(body: Mapping[str, Any]) -> Json:
    return {k: v for k, v in body.items() if v is not None}


class ArcsyncClient:
    """A connection to one arcsync server.

    ``url``: e.g. ``http://127.0.0.1:8000``; ``token``: the write token (``data/token`` or
    ``ARCSYNC_TOKEN``), or ``token_file`` to read it from; without either only reads, stop and
    e-stop are allowed.  ``timeout_s``: per request.  Use it as a context manager, or call
    :meth:`close`.
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8000",
        token: str | None = None,
        *,
        token_file: Path | str | None = None,
        timeout_s: float = 10.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        if token is None and token_file is not None:
            token = Path(token_file).read_text(encoding="utf-8").strip()
        self.url = url.rstrip("/")
        headers = {} if token is None else {"Authorization": f"Bearer {token}"}
        self.http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s, transport=transport)

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> ArcsyncClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ---- the one request path --------------------------------------------------------------
    def request(
        self, method: str, path: str, body: Any = None, params: Mapping[str, Any] | None = None
    ) -> httpx.Response:
        """Send one request; an error status raises the :class:`Refused` of its status."""
        query = None if params is None else _drop_none(params)
        r = self.http.request(method, path, json=body, params=query)
        if r.status_code >= 400:
            raise _refusal(method, path, r)
        return r

    def _json(self, method: str, path: str, body: Any = None, params: Mapping[str, Any] | None = None) -> Any:
        return self.request(method, path, body, params).json()

    # ---- health, state, machine commands -----------------------------------------------------
    def health(self) -> Json:
        """``GET /healthz`` (a 503 while the loop is stalled is answered, not raised: it is health)."""
        r = self.http.get("/healthz")
        out: Json = r.json()
        return out

    def state(self) -> Json:
        """``GET /api/state``: state, positions, errors, loop figures, queue, storage."""
        out: Json = self._json("GET", "/api/state")
        return out

    def enable(self) -> Json:
        out: Json = self._json("POST", "/api/enable")
        return out

    def disable(self) -> Json:
        out: Json = self._json("POST", "/api/disable")
        return out

    def reset(self) -> Json:
        out: Json = self._json("POST", "/api/reset")
        return out

    def stop(self) -> Json:
        """A controlled stop; clears the queue (no token needed)."""
        out: Json = self._json("POST", "/api/stop")
        return out

    def estop(self) -> Json:
        """The e-stop; latches until :meth:`reset` (no token needed)."""
        out: Json = self._json("POST", "/api/estop")
        return out

    def jog(self, direction: Literal[-1, 0, 1], speed_mm_s: float = 10.0, hold_s: float = 0.3) -> Json:
        """Start or renew a jog of all axes for ``hold_s`` [s]; ``direction`` 0 releases it."""
        out: Json = self._json("POST", "/api/jog", {"direction": direction, "speed_mm_s": speed_mm_s, "hold_s": hold_s})
        return out

    def reset_peak_following_error(self) -> Json:
        out: Json = self._json("POST", "/api/following-error/reset")
        return out

    # ---- moves -------------------------------------------------------------------------------
    def queue_move(
        self,
        targets_mm: Sequence[float],
        *,
        duration_s: float | None = None,
        profile: Profile = "cycloidal",
        max_velocity_mm_s: Sequence[float] | None = None,
        max_acceleration_mm_s2: Sequence[float] | None = None,
        max_jerk_mm_s3: Sequence[float] | None = None,
    ) -> Json:
        """``POST /api/moves``: queue a move to ``targets_mm`` (3 values [mm]) in ``duration_s``
        [s], or planned from the limits; answers ``{"id", "state", "position_in_queue"}``."""
        body = _drop_none(
            {
                "targets_mm": _three("targets_mm", targets_mm),
                "profile": profile,
                "duration_s": duration_s,
                "max_velocity_mm_s": _three("max_velocity_mm_s", max_velocity_mm_s),
                "max_acceleration_mm_s2": _three("max_acceleration_mm_s2", max_acceleration_mm_s2),
                "max_jerk_mm_s3": _three("max_jerk_mm_s3", max_jerk_mm_s3),
            }
        )
        out: Json = self._json("POST", "/api/moves", body)
        return out

    def move(
        self, targets_mm: Sequence[float], duration_s: float, *, profile: Profile = "cycloidal", timeout_s: float = 60.0
    ) -> Json:
        """Queue a move and wait for it (:meth:`wait_move`): the finished move with its metrics."""
        queued = self.queue_move(targets_mm, duration_s=duration_s, profile=profile)
        return self.wait_move(int(queued["id"]), timeout_s=timeout_s)

    def moves(self, limit: int = 100) -> list[Json]:
        out: list[Json] = self._json("GET", "/api/moves", params={"limit": limit})
        return out

    def get_move(self, move_id: int) -> Json:
        out: Json = self._json("GET", f"/api/moves/{move_id}")
        return out

    def cancel_move(self, move_id: int) -> Json:
        """``DELETE /api/moves/{id}``: take a queued move out of the queue (a running one: :meth:`stop`)."""
        out: Json = self._json("DELETE", f"/api/moves/{move_id}")
        return out

    def wait_move(self, move_id: int, timeout_s: float = 60.0, poll_s: float = DEFAULT_POLL_S) -> Json:
        """Wait until move ``move_id`` has ended; the done move (with ``metrics`` and ``run_id``).
        Raises :class:`Ended` if it was aborted or failed, :class:`WaitTimeout` after ``timeout_s``."""
        move = self._poll(f"move {move_id}", lambda: self.get_move(move_id), MOVE_FINAL, timeout_s, poll_s)
        if move["state"] != "done":
            raise Ended(f"move {move_id}", move["state"], str(move.get("reason") or move["state"]), move)
        return move

    # ---- programs ------------------------------------------------------------------------------
    def start_program(self, segments: Sequence[Mapping[str, Any]], cycles: int = 1, name: str | None = None) -> Json:
        """``POST /api/programs``: ``segments`` of ``{"kind": "move", "targets_mm": [3], "duration_s",
        "profile"?}`` and ``{"kind": "dwell", "duration_s"}``, run ``cycles`` times; checked whole
        first (:class:`Invalid` names the segment).  Answers the program (its ``id``)."""
        body = _drop_none({"segments": [dict(s) for s in segments], "cycles": cycles, "name": name})
        out: Json = self._json("POST", "/api/programs", body)
        return out

    def programs(self, limit: int = 50) -> list[Json]:
        out: list[Json] = self._json("GET", "/api/programs", params={"limit": limit})
        return out

    def get_program(self, program_id: int) -> Json:
        """A program: state, progress, and ``per_cycle`` (max tracking and sync error per cycle)."""
        out: Json = self._json("GET", f"/api/programs/{program_id}")
        return out

    def stop_program(self, program_id: int) -> Json:
        """End the program at the end of the cycle under way."""
        out: Json = self._json("POST", f"/api/programs/{program_id}/stop")
        return out

    def abort_program(self, program_id: int) -> Json:
        """End the program now, with a controlled stop of the machine."""
        out: Json = self._json("POST", f"/api/programs/{program_id}/abort")
        return out

    def wait_program(self, program_id: int, timeout_s: float = 3600.0, poll_s: float = 0.2) -> Json:
        """Wait for program ``program_id`` to end; the program (``done`` or ``stopped``) with its
        per-cycle rows.  Raises :class:`Ended` if aborted or failed, :class:`WaitTimeout` after ``timeout_s``."""
        what = f"program {program_id}"
        record = self._poll(what, lambda: self.get_program(program_id), PROGRAM_FINAL, timeout_s, poll_s)
        if record["state"] not in ("done", "stopped"):
            raise Ended(what, record["state"], str(record.get("message") or record["state"]), record)
        return record

    # ---- scope and captures --------------------------------------------------------------------
    def arm_scope(
        self,
        channel: str | None = None,
        level: float | None = None,
        *,
        edge: Literal["rising", "falling", "either"] = "rising",
        trigger: Literal["level", "move_start", "trip", "estop"] = "level",
        pre_trigger_s: float = 0.05,
        post_trigger_s: float = 0.2,
        mode: Literal["single", "repeat"] = "single",
    ) -> Json:
        """``POST /api/scope``: arm on ``channel`` (a trace column, e.g. ``tracking_error_mm_0``)
        crossing ``level`` on ``edge``, or on an event ``trigger``; answers the scope's state."""
        body = _drop_none(
            {
                "trigger": trigger,
                "channel": channel,
                "level": level,
                "edge": edge,
                "pre_trigger_s": pre_trigger_s,
                "post_trigger_s": post_trigger_s,
                "mode": mode,
            }
        )
        out: Json = self._json("POST", "/api/scope", body)
        return out

    def scope(self) -> Json:
        """``GET /api/scope``: ``idle``, ``armed`` or ``capturing``, the settings, this arm's captures."""
        out: Json = self._json("GET", "/api/scope")
        return out

    def disarm_scope(self) -> Json:
        out: Json = self._json("DELETE", "/api/scope")
        return out

    def captures(self, limit: int = 50) -> list[Json]:
        out: list[Json] = self._json("GET", "/api/captures", params={"limit": limit})
        return out

    def get_capture(self, capture_id: int) -> Json:
        """A capture: its run, with the trigger in ``params`` and the row counts in ``metrics``."""
        out: Json = self._json("GET", f"/api/captures/{capture_id}")
        return out

    def capture_csv(self, capture_id: int) -> str:
        """A capture's rows, full rate, as CSV text (the run's trace columns)."""
        return self.request("GET", f"/api/captures/{capture_id}.csv").text

    def wait_capture(self, timeout_s: float = 60.0, poll_s: float = 0.1) -> Json:
        """Wait until the armed scope has stored a capture; that capture.  :class:`WaitTimeout`
        after ``timeout_s`` (the trigger never came), :class:`Ended` if it was disarmed meanwhile."""
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.scope()
            if state["captures"]:
                return self.get_capture(int(state["captures"][-1]))
            if state["state"] == "idle":
                raise Ended("scope", "idle", "disarmed before a capture was stored", state)
            if time.monotonic() >= deadline:
                raise WaitTimeout("scope", timeout_s, state)
            time.sleep(poll_s)

    # ---- gains, controller, estimates --------------------------------------------------------
    def gains(self, controller: str | None = None) -> Json:
        """The gains in force (of ``controller``, default the active one) and their ranges."""
        out: Json = self._json("GET", "/api/gains", params={"controller": controller})
        return out

    def set_gains(self, gains: Mapping[str, Any], controller: str | None = None) -> Json:
        """``PATCH /api/gains``: validated whole, applied at one cycle boundary; the values in force."""
        out: Json = self._json("PATCH", "/api/gains", _drop_none({"controller": controller, "gains": dict(gains)}))
        return out

    def set_controller(self, controller: str) -> Json:
        out: Json = self._json("PUT", "/api/controller", {"controller": controller})
        return out

    def estimates(self) -> Json:
        out: Json = self._json("GET", "/api/estimates")
        return out

    def save_config(self, file_name: str | None = None) -> Json:
        """``POST /api/config/save``: write the gains, limits and estimator in force to a new YAML
        file beside the start-up config (``file_name``: a plain ``.yaml`` name; None: the server
        picks one); answers its ``path`` and what it could not hold (``not_saved``)."""
        out: Json = self._json("POST", "/api/config/save", _drop_none({"file_name": file_name}))
        return out

    # ---- telemetry ---------------------------------------------------------------------------
    def telemetry(self, seconds: float = 1.0, every: int = 10, since_tick: int | None = None) -> Json:
        """``GET /api/telemetry``: the last ``seconds`` of rows, every ``every``-th, by column."""
        out: Json = self._json(
            "GET", "/api/telemetry", params={"seconds": seconds, "every": every, "since_tick": since_tick}
        )
        return out

    def telemetry_stream(self, rate_hz: float = 10.0, fields: Sequence[str] | None = None) -> Iterator[Json]:
        """Samples from the telemetry WebSocket at ``rate_hz`` (1-100), forever (break to stop)."""
        from websockets.sync.client import connect  # only a streaming script needs it

        ws_url = "ws" + self.url.removeprefix("http") + "/api/telemetry/ws"
        with connect(ws_url) as ws:
            ws.send(json.dumps(_drop_none({"rate_hz": rate_hz, "fields": None if fields is None else list(fields)})))
            while True:
                message: Json = json.loads(ws.recv())
                if "error" in message:
                    raise Refused("WS", "/api/telemetry/ws", 422, str(message["error"]), message)
                if "subscribed" not in message:
                    yield message

    # ---- runs, traces, events ----------------------------------------------------------------
    def runs(self, limit: int = 50, kind: str | None = None, before_id: int | None = None) -> list[Json]:
        """Recorded runs, newest first (``kind``: move, trip, identify, program, capture)."""
        out: list[Json] = self._json("GET", "/api/runs", params={"limit": limit, "kind": kind, "before_id": before_id})
        return out

    def get_run(self, run_id: int) -> Json:
        out: Json = self._json("GET", f"/api/runs/{run_id}")
        return out

    def trace_csv(self, run_id: int) -> str:
        """A run's full-rate trace as CSV text (header, then one row per period)."""
        return self.request("GET", f"/api/runs/{run_id}/trace.csv").text

    def events(
        self, since_id: int = 0, limit: int = 200, kind: str | None = None, before_id: int | None = None
    ) -> list[Json]:
        """The audit and event log: oldest first from ``since_id``, or the newest below ``before_id``."""
        out: list[Json] = self._json(
            "GET", "/api/events", params={"since_id": since_id, "limit": limit, "kind": kind, "before_id": before_id}
        )
        return out

    def metrics_text(self) -> str:
        """``GET /metrics``: Prometheus text."""
        return self.request("GET", "/metrics").text

    # ---- experiments, identification, fault injection -------------------------------------------
    def start_experiment(self, controllers: Sequence[str] | None = None, trials: int = 10, seed: int = 0) -> Json:
        body = _drop_none({"controllers": None if controllers is None else list(controllers)})
        out: Json = self._json("POST", "/api/experiments", {**body, "trials": trials, "seed": seed})
        return out

    def get_experiment(self, experiment_id: int) -> Json:
        out: Json = self._json("GET", f"/api/experiments/{experiment_id}")
        return out

    def identify(self, n_strokes: int = 4, command_fraction: float = 0.7, apply: bool = False) -> Json:
        """``POST /api/identify?wait=false``: start an identification; follow it with
        :meth:`wait_identification` (the answer's ``id``)."""
        body = {"n_strokes": n_strokes, "command_fraction": command_fraction, "apply": apply}
        out: Json = self._json("POST", "/api/identify", body, params={"wait": "false"})
        return out

    def get_identification(self, session_id: int) -> Json:
        out: Json = self._json("GET", f"/api/identify/{session_id}")
        return out

    def wait_identification(self, session_id: int, timeout_s: float = 120.0, poll_s: float = 0.2) -> Json:
        """Wait for identification ``session_id`` to end; its record with ``result``.  Raises
        :class:`Ended` if it was aborted or failed, :class:`WaitTimeout` after ``timeout_s``."""
        what = f"identification {session_id}"
        record = self._poll(what, lambda: self.get_identification(session_id), IDENTIFY_FINAL, timeout_s, poll_s)
        if record["state"] != "done":
            raise Ended(what, record["state"], str(record.get("message") or record["state"]), record)
        return record

    def apply_identification(self, run_id: int) -> Json:
        out: Json = self._json("POST", f"/api/identify/{run_id}/apply")
        return out

    def inject_fault(self, kind: str, **options: Any) -> Json:
        """``POST /api/sim/faults`` (only where the config enables it): ``axis``, ``jump_mm``, ..."""
        out: Json = self._json("POST", "/api/sim/faults", {"kind": kind, **options})
        return out

    # ---- polling -----------------------------------------------------------------------------
    def _poll(
        self, what: str, read: Callable[[], Json], final: frozenset[str], timeout_s: float, poll_s: float
    ) -> Json:
        """``read()`` until its ``state`` is in ``final``; :class:`WaitTimeout` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        record: Json | None = None
        while True:
            record = read()
            if record.get("state") in final:
                return record
            if time.monotonic() >= deadline:
                raise WaitTimeout(what, timeout_s, record)
            time.sleep(poll_s)


def _refusal(method: str, path: str, r: httpx.Response) -> Refused:
    """The exception of an error answer: its status's class, the server's detail and body."""
    try:
        body: Any = r.json()
    except ValueError:
        body = r.text
    detail = body.get("detail") if isinstance(body, dict) else None
    if not isinstance(detail, str):
        detail = json.dumps(detail) if detail is not None else (r.text or r.reason_phrase)
    cls = REFUSALS.get(r.status_code, Refused)
    return cls(method, path, r.status_code, detail, body)
