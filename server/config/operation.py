"""How the service runs: ``loop``, ``safety``, ``server`` (console, limits, e-stop port) and ``storage``."""

from __future__ import annotations

import ipaddress
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, model_validator

from arcsync_core.registry import ControllerName
from server.config.fields import NonNegative, NonNegativePerAxis, PerAxis, Positive, PositivePerAxis, Strict


class SafetyConfig(Strict):
    """Interlocks the loop enforces every period (LinuxCNC's FERROR/MIN_FERROR for following error)."""

    soft_min_mm: PerAxis = [-5.0, -5.0, -5.0]
    soft_max_mm: PerAxis = [105.0, 105.0, 105.0]
    following_error_at_rest_mm: PositivePerAxis = [0.5, 0.5, 0.5]
    following_error_at_speed_mm: PositivePerAxis = [2.0, 2.0, 2.0]
    full_speed_mm_s: PositivePerAxis = [100.0, 100.0, 100.0]
    sync_error_trip_mm: Positive = 1.0
    max_velocity_mm_s: PositivePerAxis = [150.0, 150.0, 150.0]
    max_acceleration_mm_s2: PositivePerAxis = [1500.0, 1500.0, 1500.0]
    stop_deceleration_mm_s2: PositivePerAxis = [500.0, 500.0, 500.0]
    # A measured position beyond a soft limit by more than this trips soft_limit (the reference
    # itself never leaves the limits; this is how far the axis may overshoot it).
    soft_limit_margin_mm: NonNegativePerAxis = [0.5, 0.5, 0.5]
    # A measured speed above max_velocity_mm_s by more than this trips overspeed.
    overspeed_margin_mm_s: NonNegativePerAxis = [20.0, 20.0, 20.0]
    # A move is refused when the worst plant believed possible needs more than this share of
    # the command limit to follow it; the rest is headroom for feedback.
    feedforward_share: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.9
    # The worst plant is the adaptive box's upper corner capped at this × the nominal θ1, θ2.
    nominal_margin: Annotated[float, Field(ge=1, le=100, allow_inf_nan=False)] = 1.5
    max_move_duration_s: Annotated[float, Field(gt=0, le=86_400, allow_inf_nan=False)] = 3600.0
    # IEC 60204-1 stop category of the e-stop: 0 removes torque at once; 1 stops the axes
    # together at max_acceleration_mm_s2, then removes torque (trips are always category 0).
    estop_category: Literal[0, 1] = 1
    # Longest controlled stop before torque is removed anyway (e-stop category 1, disable) [s].
    brake_timeout_s: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 0.5

    @model_validator(mode="after")
    def _limits(self) -> SafetyConfig:
        for axis in range(3):
            lo, hi = self.soft_min_mm[axis], self.soft_max_mm[axis]
            if lo >= hi:
                raise ValueError(f"soft_min_mm[{axis}]: {lo} must be below soft_max_mm[{axis}] {hi}")
            rest, speed = self.following_error_at_rest_mm[axis], self.following_error_at_speed_mm[axis]
            if rest > speed:
                raise ValueError(
                    f"following_error_at_rest_mm[{axis}]: {rest} must not exceed following_error_at_speed_mm {speed}"
                )
        return self


class LoopConfig(Strict):
    controller: ControllerName = "arc"  # any registered controller (arcsync_core.registry)
    settle_s: NonNegative = 0.6
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 50
    # The API reports fault loop_stalled (and refuses writes, /healthz 503) while the loop's
    # heartbeat is older than this [s].
    stall_timeout_s: Annotated[float, Field(ge=0.005, le=10, allow_inf_nan=False)] = 0.05
    # The loop trips loop_stalled itself when one of its periods lasted longer than this [s] with
    # the axes under control.  Longer than the API's report: this shared host stalled the loop
    # 56 ms under a full test run, which the axes ride out; 0.1 s matches the CANopen drives'
    # default consumer heartbeat, after which they quick-stop on their own anyway.
    max_period_s: Annotated[float, Field(ge=0.005, le=10, allow_inf_nan=False)] = 0.1

    @model_validator(mode="after")
    def _stall_below_trip(self) -> LoopConfig:
        if self.max_period_s < self.stall_timeout_s:
            raise ValueError(
                f"max_period_s: {self.max_period_s} s must be at least stall_timeout_s {self.stall_timeout_s} s"
            )
        return self

    # Moves the queue may hold; one more is refused (409).  10,000 is hours of real work, and
    # bounds what a runaway script can pile up (1,000 one-hour moves went in in 5.5 s).
    max_queued_moves: Annotated[int, Field(ge=1, le=100_000)] = 10_000


class ConsoleConfig(Strict):
    """The operator console (viser) served through the API's port at ``/viser/``."""

    enabled: bool = True
    viser_port: Annotated[int, Field(ge=0, le=65535)] = 0  # 0: any free port (viser listens on 127.0.0.1 only)
    scene_hz: Annotated[float, Field(ge=1, le=60, allow_inf_nan=False)] = 30.0
    plot_hz: Annotated[float, Field(ge=1, le=30, allow_inf_nan=False)] = 15.0
    plot_window_s: Annotated[float, Field(ge=0.5, le=10, allow_inf_nan=False)] = 5.0
    plot_points: Annotated[int, Field(ge=50, le=2000)] = 250
    stage_spacing_mm: Positive = 60.0  # distance between the three stages in the 3D view
    jog_velocity_mm_s: Positive = 10.0  # speed of the console's hold-to-jog buttons
    jog_deadman_s: Annotated[float, Field(ge=0.05, le=2, allow_inf_nan=False)] = 0.3

    @model_validator(mode="after")
    def _plots_within_frames(self) -> ConsoleConfig:
        # The plots redraw on every n-th scene frame: they cannot redraw more often than the scene.
        if self.plot_hz > self.scene_hz:
            raise ValueError(f"plot_hz: {self.plot_hz} Hz must be at most scene_hz {self.scene_hz} Hz")
        return self


class LimitsConfig(Strict):
    """``server.limits``: what one request and one client may cost the API, enforced by the HTTP
    protocol itself (:mod:`server.api.edge`) before any of it reaches the app, whatever the framing."""

    # The request line and all headers together [bytes]; above: 431 and the connection closed.
    max_header_bytes: Annotated[int, Field(ge=1024, le=1_048_576)] = 16 * 1024
    max_header_count: Annotated[int, Field(ge=8, le=1000)] = 100  # above: 431
    # A request body [bytes], declared (Content-Length) or streamed (chunked); above: 413 and closed.
    max_body_bytes: Annotated[int, Field(ge=0, le=16 * 1024 * 1024)] = 64 * 1024
    # From a connection's first byte (or from its opening) to the end of its headers [s]; then 408, closed.
    header_timeout_s: Annotated[float, Field(ge=0.1, le=60, allow_inf_nan=False)] = 5.0
    # From the end of the headers to the end of the body [s]; then 408, closed.
    body_timeout_s: Annotated[float, Field(ge=0.1, le=300, allow_inf_nan=False)] = 10.0
    # An idle keep-alive connection is closed after this [s] (uvicorn's timeout_keep_alive, whole seconds).
    keep_alive_timeout_s: Annotated[int, Field(ge=1, le=300)] = 5
    # Open connections at once; one more is answered 503 and closed at once.  The e-stop port has its own.
    max_connections: Annotated[int, Field(ge=8, le=100_000)] = 1000


class EstopPortConfig(Strict):
    """``server.estop``: the e-stop's own listener, a small process that answers only ``POST /api/estop``
    and raises the loop's shared-memory e-stop request, so that it never queues behind the API."""

    enabled: bool = True
    host: str = "127.0.0.1"
    # None: the API's port + 1 (8001 for the reference); 0: any free port (reported by /healthz).
    port: Annotated[int, Field(ge=0, le=65535)] | None = None
    max_connections: Annotated[int, Field(ge=1, le=1024)] = 16  # beyond: the oldest idle one is dropped
    max_header_bytes: Annotated[int, Field(ge=256, le=65536)] = 4096
    header_timeout_s: Annotated[float, Field(ge=0.05, le=10, allow_inf_nan=False)] = 1.0
    # How long the listener waits for the loop to latch the e-stop before answering 503 [s] (the request
    # stays raised: a loop that resumes latches it at once).
    ack_timeout_s: Annotated[float, Field(ge=0.005, le=5, allow_inf_nan=False)] = 0.2
    # SCHED_FIFO priority of the listener (0: normal scheduling); keep it below loop.realtime_priority.
    realtime_priority: Annotated[int, Field(ge=0, le=98)] = 40


def _proxy_address(value: str) -> str:
    """An IP address or network (``127.0.0.1``, ``10.0.0.0/8``), or ValueError naming it."""
    try:
        ipaddress.ip_network(value, strict=False)
    except ValueError:
        raise ValueError(f"{value!r} is not an IP address or network (e.g. 10.0.0.5 or 10.0.0.0/24)") from None
    return value


ProxyAddress = Annotated[str, AfterValidator(_proxy_address)]


class ServerConfig(Strict):
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    data_dir: str = "data"
    # The reverse proxies whose X-Forwarded-For and X-Forwarded-Proto are believed (addresses or
    # networks); none by default: the client is the socket's peer, whatever a header claims.
    trusted_proxies: Annotated[list[ProxyAddress], Field(max_length=64)] = []
    console: ConsoleConfig = ConsoleConfig()
    limits: LimitsConfig = LimitsConfig()
    estop: EstopPortConfig = EstopPortConfig()


class StorageConfig(Strict):
    """``storage``: trace retention and the free-disk floor (traces take ~390 KB per second of motion)."""

    # Finished runs older than this are deleted with their traces [days].
    retention_days: Annotated[float, Field(gt=0, le=36_500, allow_inf_nan=False)] = 30.0
    # The traces' total bound [MB]; the oldest finished runs go first (4000 MB: ~3 h of motion).
    max_trace_mb: Annotated[float, Field(gt=0, le=10_000_000, allow_inf_nan=False)] = 4000.0
    # Moves are refused while the data directory's filesystem has less free than this [MB].
    min_free_disk_mb: Annotated[float, Field(ge=0, le=1e9, allow_inf_nan=False)] = 500.0
    # How often retention runs, besides at start [s].
    enforce_interval_s: Annotated[float, Field(ge=1, le=86_400, allow_inf_nan=False)] = 60.0
