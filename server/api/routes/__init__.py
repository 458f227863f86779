"""The API's routes, one module per resource, each an :class:`fastapi.APIRouter` named ``router``.

:mod:`server.api.app` includes them in the order of :data:`ROUTERS` (which is also their order
in the OpenAPI document); ``faults`` only where the config enables fault injection.  Routes take
what they share (the service, the writer's token, the registry) from :mod:`server.api.deps`.

- ``pages``: the landing page and the API docs page (not in the schema);
- ``machine``: health, state, enable/disable/reset, stop and e-stop, jog, the peak following error;
- ``moves``: queue, list, read and cancel moves;
- ``gains``: gains, the active controller, the adaptive estimates;
- ``telemetry``: the last seconds of trace rows, and the telemetry WebSocket;
- ``runs``: recorded runs, their trace as CSV, the event log;
- ``experiments``, ``identify``: batch experiments and identification on the live machine;
- ``programs``: motion programs (moves and dwells repeated), their per-cycle metrics;
- ``scope``: the triggered scope and its captures;
- ``config``: the configuration in force saved to a new file;
- ``tuning``: tuning campaigns, offline in a worker (progress, results, the Pareto figure);
- ``metrics``: Prometheus text of the loop's counters and histograms;
- ``faults``: fault injection into the sim (or emulated CANopen) HAL.
"""

from __future__ import annotations

from fastapi import APIRouter

from server.api.routes import (
    config,
    experiments,
    gains,
    identify,
    machine,
    metrics,
    moves,
    pages,
    programs,
    runs,
    scope,
    telemetry,
    tuning,
)

ROUTERS: tuple[APIRouter, ...] = (
    pages.router,
    machine.router,
    moves.router,
    gains.router,
    telemetry.router,
    runs.router,
    experiments.router,
    identify.router,
    programs.router,
    scope.router,
    config.router,
    tuning.router,
    metrics.router,
)
"""Every router but ``faults``, in the order they are included."""
