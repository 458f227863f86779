"""What every console shows alike, operators and watchers: the state badge, the freshness line, the
loop-health alarm, who is connected, the runs, the fault history and the loop figures.

These live in viser's server-wide GUI (one copy, sent to every client); each operator's own
controls (:mod:`server.console.panel`) are per-client elements placed between them by
:data:`ORDER`.  Written by the publisher thread only.
"""

from __future__ import annotations

import html
import time
from datetime import UTC, datetime
from typing import Any

from server.console.door import OPERATOR

STATE_COLOURS = {
    "disabled": "#6b7280",
    "enabled": "#15803d",
    "moving": "#1d4ed8",
    "fault": "#b45309",
    "estop": "#b91c1c",
}

ORDER = {
    "badge": 1.0,
    "freshness": 2.0,
    "health": 3.0,
    "who": 4.0,
    # per client, 10-69: an operator's controls (panel.py), a watcher's note
    "runs": 70.0,
    "faults": 71.0,
    "loop": 72.0,
    "programs": 73.0,
    "captures": 74.0,
}
"""Where each element sits in the panel (viser sorts a container's children by ``order``): the
shared displays around each client's own controls."""

LATE_SHARE_ALARM = 0.005
"""Loop-health alarm when more than this share of the last window's periods were late."""
P99_ALARM_FACTOR = 1.2
"""Loop-health alarm when the p99 period exceeds the configured period by this factor."""
RUN_ROWS = 8
"""Runs listed (every kind, newest first)."""
FAULT_ROWS = 6
"""Trips listed in the fault history (newest first)."""


def state_badge_html(state: str, fault: dict[str, Any] | None, controller: str) -> str:
    """The big coloured state line at the top of the panel."""
    colour = STATE_COLOURS.get(state, "#6b7280")
    detail = ""
    if fault:
        detail = f"<div style='font-size:0.8em;margin-top:2px'>{html.escape(str(fault.get('message', '')))}</div>"
    hint = {"estop": " — reset, then enable", "fault": " — reset, then enable", "disabled": " — enable to move"}
    return (
        f"<div data-testid='state-badge' data-state='{html.escape(state)}' style='background:{colour};"
        f"color:white;border-radius:6px;padding:6px 10px;font-weight:600;font-family:sans-serif'>"
        f"{html.escape(state.upper())}<span style='font-weight:400'>{html.escape(hint.get(state, ''))}"
        f" · {html.escape(controller.upper())}</span>{detail}</div>"
    )


def freshness_html(updated_s: float, tick: int) -> str:
    """The line that says how fresh the console is: the wall time of its last update (epoch ``updated_s``)
    and the loop tick it showed.  The landing page reads ``data-updated-ms`` from the frame and turns
    its header red when it stops changing (a page cannot tell from the server that it went quiet)."""
    stamp = datetime.fromtimestamp(updated_s, UTC).strftime("%H:%M:%S.%f")[:-5]
    return (
        f"<div data-testid='freshness' data-updated-ms='{int(1e3 * updated_s)}' data-tick='{tick}' "
        f"style='font-size:0.8em;color:#6b7280;font-family:ui-monospace,monospace'>"
        f"updated {stamp} UTC · tick {tick}</div>"
    )


def health_alarm(loop_stats: dict[str, Any], late_before: int | None, periods: int, dt_s: float) -> str:
    """The loop-health alarm's text ("" when healthy): late periods since ``late_before`` (the
    counter a window ago) above :data:`LATE_SHARE_ALARM` of ``periods``, or a p99 period above
    :data:`P99_ALARM_FACTOR` × ``dt_s``."""
    problems = []
    late_now = int(loop_stats["late_periods"])
    if late_before is not None and periods > 0:
        new_late = late_now - late_before
        if new_late > LATE_SHARE_ALARM * periods:
            problems.append(f"{new_late} late periods in the last {periods * dt_s:.0f} s")
    p99_us = float(loop_stats["p99_period_us"])
    if p99_us > P99_ALARM_FACTOR * 1e6 * dt_s:
        problems.append(f"p99 period {p99_us:.0f} µs (period {1e6 * dt_s:.0f} µs)")
    return "; ".join(problems)


def health_html(alarm: str) -> str:
    if not alarm:
        return "<div data-testid='loop-health' data-alarm='false'></div>"
    return (
        "<div data-testid='loop-health' data-alarm='true' style='background:#fef3c7;color:#92400e;"
        "border:1px solid #f59e0b;border-radius:4px;padding:3px 8px;font-size:0.85em'>"
        f"⚠ LOOP: {html.escape(alarm)}</div>"
    )


def who_markdown(roles: dict[int, str]) -> str:
    """Who is connected: the count, and which consoles hold the token (their viser client ids)."""
    operators = sorted(c for c, r in roles.items() if r == OPERATOR)
    watchers = sorted(c for c, r in roles.items() if r != OPERATOR)

    def ids(group: list[int]) -> str:
        return ", ".join(f"#{c}" for c in group) or "none"

    return (
        f"**{len(roles)} console{'s' if len(roles) != 1 else ''} connected** · "
        f"operators (token): {ids(operators)} · watchers: {ids(watchers)}"
    )


def _when(value: Any) -> str:
    """A run's ``created_at`` (epoch seconds or ISO text) as HH:MM:SS UTC."""
    if isinstance(value, int | float):
        return datetime.fromtimestamp(float(value), UTC).strftime("%H:%M:%S")
    text = str(value or "")
    return text[11:19] if len(text) >= 19 else text


def _micrometres(value_mm: Any) -> str:
    return "–" if value_mm is None else f"{1e3 * float(value_mm):.1f}"


def _cell(text: Any) -> str:
    """Text for one markdown table cell: escaped, no pipes, one line, not too long."""
    flat = html.escape(str(text)).replace("|", "/").replace("\n", " ")
    return flat if len(flat) <= 60 else flat[:57] + "…"


def runs_markdown(runs: list[dict[str, Any]]) -> str:
    """Runs of every kind, newest first: kind, state and why it ended, errors, a CSV link."""
    if not runs:
        return "No runs yet."
    lines = ["| run | kind | state | why | max e [µm] | trace |", "|---|---|---|---|---|---|"]
    for run in runs:
        m = run.get("metrics") or {}
        params = run.get("params") or {}
        kind = str(run["kind"])
        if kind == "move" and "move_id" in params:
            kind = f"move {params['move_id']}"
        lines.append(
            f"| {run['id']} | {_cell(kind)} | {_cell(run['state'])} | {_cell(run.get('message') or '–')} "
            f"| {_micrometres(m.get('max_tracking_error_mm'))} | [CSV](/api/runs/{run['id']}/trace.csv) |"
        )
    return "\n".join(lines)


def faults_markdown(trips: list[dict[str, Any]]) -> str:
    """Every trip (newest first) with its cause and a link to its run: the 2 s of trace before it."""
    if not trips:
        return "No trips."
    lines = ["| when | cause | axis | why | 2 s before |", "|---|---|---|---|---|"]
    for run in trips:
        params = run.get("params") or {}
        axis = params.get("axis")
        lines.append(
            f"| {_when(run.get('created_at'))} | {_cell(params.get('code', '?'))} | "
            f"{'–' if axis is None else axis} | {_cell(run.get('message') or '')} | "
            f"[run {run['id']}](/api/runs/{run['id']}/trace.csv) |"
        )
    return "\n".join(lines)


def loop_text(loop_stats: dict[str, Any]) -> str:
    return (
        f"rate {loop_stats['rate_hz']:.0f} Hz · p99 period {loop_stats['p99_period_us']:.0f} µs · "
        f"late periods {loop_stats['late_periods']} · controller p99 {loop_stats['p99_compute_us']:.0f} µs · "
        f"real-time {'yes' if loop_stats['realtime'] else 'no'}"
    )


def bus_markdown(bus: dict[str, Any]) -> str:
    """The CANopen counters an operator watches: late TPDO cycles, heartbeat ages, the last EMCY."""
    ages = " / ".join(f"{1e3 * age:.0f}" for age in bus["heartbeat_age_s"])
    last = html.escape(str(bus.get("last_emcy") or "none"))
    return (
        f"CANopen: late TPDO cycles {bus['late_tpdo_cycles']} of {bus['cycles']} "
        f"(longest run {bus['longest_late_run']}) · heartbeat ages {ages} ms · last EMCY {last}"
    )


def wall_time_s() -> float:
    """Seconds since the epoch (the freshness line's clock)."""
    return time.time()
