"""The YAML configuration: validated with pydantic at the edge, then turned into core objects.

Every per-axis value is a list of exactly three numbers; NaN and infinity are refused; unknown
keys are refused (a typo is an error, not a silent default).  Any failure raises
:class:`arcsync_core.ConfigError` naming the YAML path, the value and the bound, e.g.
``configs/x.yaml: controllers.arc.k_v_s_mm[1]: -0.3: Input should be greater than 0``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from arcsync_core.controllers import AdaptiveController, AnyController, ControllerKind, PidController
from arcsync_core.errors import ArcsyncError, ConfigError
from arcsync_core.estimators import VelocityEstimator
from arcsync_core.plant import LoadChange, PlantParams
from arcsync_core.simulate import Scenario
from arcsync_core.trajectory import Move, MoveSequence, back_and_forth, plan_move

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
PerAxis = Annotated[list[Finite], Field(min_length=3, max_length=3)]
PositivePerAxis = Annotated[list[Positive], Field(min_length=3, max_length=3)]
NonNegativePerAxis = Annotated[list[NonNegative], Field(min_length=3, max_length=3)]
Range = Annotated[list[Finite], Field(min_length=2, max_length=2)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DisturbanceConfig(Strict):
    amplitude_v: NonNegative = 0.0
    frequency_hz: NonNegative = 0.0


class LoadChangeConfig(Strict):
    axis: Annotated[int, Field(ge=0, le=2)]
    time_s: NonNegative
    theta1_scale: Positive = 1.0
    theta2_scale: Positive = 1.0
    ramp_s: NonNegative = 0.0


class PlantConfig(Strict):
    theta1_nominal_v_s2_mm: Positive
    theta2_nominal_v_s_mm: Positive
    load_scale: PositivePerAxis = [1.0, 1.0, 1.0]
    theta_draw_range: Range = [0.7, 1.4]
    coulomb_range_v: Range = [0.1, 0.4]
    static_ratio: Annotated[float, Field(ge=1, allow_inf_nan=False)] = 1.4
    stribeck_velocity_mm_s: Positive = 2.0
    encoder_counts_per_rev: Annotated[int, Field(ge=0)] = 4096
    roller_radius_mm: Positive = 10.0
    command_limit_v: Positive = 10.0
    dac_bits: Annotated[int, Field(ge=0, le=32)] = 12
    substeps: Annotated[int, Field(ge=1, le=1000)] = 10
    position_noise_mm: NonNegative = 0.0
    disturbance: DisturbanceConfig = DisturbanceConfig()
    load_changes: list[LoadChangeConfig] = []

    @model_validator(mode="after")
    def _ranges(self) -> PlantConfig:
        lo, hi = self.theta_draw_range
        if not 0 < lo <= hi:
            raise ValueError(f"theta_draw_range: {self.theta_draw_range} must satisfy 0 < low <= high")
        clo, chi = self.coulomb_range_v
        if not 0 <= clo <= chi:
            raise ValueError(f"coulomb_range_v: {self.coulomb_range_v} must satisfy 0 <= low <= high")
        return self


class BackAndForthConfig(Strict):
    distance_mm: Finite
    move_s: Positive
    dwell_s: NonNegative
    repeats: Annotated[int, Field(ge=1, le=100_000)]


class TrajectoryConfig(Strict):
    profile: Literal["cycloidal", "trapezoidal", "scurve"] = "cycloidal"
    start_mm: PerAxis = [0.0, 0.0, 0.0]
    targets_mm: PerAxis | None = None
    duration_s: Positive | None = None
    max_velocity_mm_s: PositivePerAxis | None = None
    max_acceleration_mm_s2: PositivePerAxis | None = None
    max_jerk_mm_s3: PositivePerAxis | None = None
    back_and_forth: BackAndForthConfig | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> TrajectoryConfig:
        if (self.targets_mm is None) == (self.back_and_forth is None):
            raise ValueError("give exactly one of targets_mm (one move) or back_and_forth (a sequence)")
        return self


class EstimatorConfig(Strict):
    kind: Literal["backward", "filtered", "observer"] = "observer"
    cutoff_hz: Positive = 150.0
    bandwidth_hz: Positive = 60.0
    use_reference_acceleration: bool = True


class SyncConfig(Strict):
    kp_1_s: PositivePerAxis
    ks_1_s: NonNegativePerAxis


class PidConfig(Strict):
    kp_v_mm: NonNegativePerAxis
    ki_v_mm_s: NonNegativePerAxis
    kd_v_s_mm: NonNegativePerAxis
    ks_v_mm: NonNegativePerAxis = [0.0, 0.0, 0.0]


class AdaptiveConfig(Strict):
    k_v_s_mm: PositivePerAxis
    gamma_theta1: NonNegativePerAxis
    gamma_theta2: NonNegativePerAxis
    gamma_d: NonNegativePerAxis


class ArcConfig(AdaptiveConfig):
    epsilon_theta1: PositivePerAxis
    epsilon_theta2: PositivePerAxis
    epsilon_d: PositivePerAxis


class EstimateBox(Strict):
    initial: PerAxis
    min: PerAxis
    max: PerAxis

    @model_validator(mode="after")
    def _inside(self) -> EstimateBox:
        for axis in range(3):
            lo, hi, x0 = self.min[axis], self.max[axis], self.initial[axis]
            if lo > hi:
                raise ValueError(f"min[{axis}]: {lo} is above max[{axis}] {hi}")
            if not lo <= x0 <= hi:
                raise ValueError(f"initial[{axis}]: {x0} is outside its box [{lo}, {hi}]")
        return self


class EstimatesConfig(Strict):
    theta1_v_s2_mm: EstimateBox
    theta2_v_s_mm: EstimateBox
    d_v: EstimateBox

    @model_validator(mode="after")
    def _positive_inertia(self) -> EstimatesConfig:
        for axis, lo in enumerate(self.theta1_v_s2_mm.min):
            if lo <= 0:
                raise ValueError(f"theta1_v_s2_mm.min[{axis}]: {lo} must be > 0 (θ1 is an inertia)")
        return self


class ControllersConfig(Strict):
    sync: SyncConfig
    pid: PidConfig
    ac: AdaptiveConfig
    arc: ArcConfig
    estimates: EstimatesConfig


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


class FaultConfig(Strict):
    # estop_input presses the sim HAL's e-stop input at at_s, estop_release pulls it back out.
    kind: Literal[
        "feedback_loss", "encoder_jump", "stuck_axis", "drive_fault", "software_error", "estop_input", "estop_release"
    ]
    axis: Annotated[int, Field(ge=0, le=2)] | None = None
    at_s: NonNegative | None = None
    jump_mm: Finite = 1.0


class SimConfig(Strict):
    seed: Annotated[int, Field(ge=0)] = 0
    trial: Annotated[int, Field(ge=0, le=100_000)] = 0
    faults: list[FaultConfig] = []
    fault_endpoint: bool = False
    # 1: a command acts one period after it is written, as a CiA 402 drive applies a synchronous
    # RPDO at the next SYNC (the machine then predicts one period ahead, as for CANopen).
    command_lag_cycles: Annotated[int, Field(ge=0, le=1)] = 0


CAN_BITRATES_BIT_S = (10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)
"""The CiA 301 bit rates a CANopen bus may run at [bit/s]."""


class CanopenUnitsConfig(Strict):
    """How the drives' integers map to the sim HAL's units, so that the controller is unchanged."""

    counts_per_mm: Annotated[float, Field(gt=0, le=1e7, allow_inf_nan=False)]  # counts/mm of 0x6064
    velocity_units_per_mm_s: Annotated[float, Field(gt=0, le=1e7, allow_inf_nan=False)] = 1000.0  # of 0x606C
    # ‰ of rated torque (0x6071/0x6077) per volt of controller command: the drive's torque per
    # volt is what θ1, θ2 and d of the plant model were identified in.
    torque_per_mille_per_v: Annotated[float, Field(gt=0, le=3276.7, allow_inf_nan=False)]


class MasterSilenceConfig(Strict):
    """``hal.canopen.emulator.master_silence``, for tests of the drives' lost-master reaction.

    ``after_enable_s`` [s] after the first enable the master's loop blocks for ``silent_s`` [s]
    (as a hung master's would): no SYNC, no RPDO, no heartbeat.  Then it resumes.
    """

    after_enable_s: Annotated[float, Field(ge=0, le=60, allow_inf_nan=False)] = 0.3
    silent_s: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 0.5


class CanopenEmulatorConfig(Strict):
    """Emulated drives started inside the loop process (``interface: virtual`` only)."""

    refuse_mode_axes: Annotated[list[Annotated[int, Field(ge=0, le=2)]], Field(max_length=3)] = []
    # The emulated drives' own node ids when they differ from hal.canopen.node_ids (to test a node
    # id that does not answer); None: the same.
    node_ids: Annotated[list[Annotated[int, Field(ge=1, le=127)]], Field(min_length=3, max_length=3)] | None = None
    master_silence: MasterSilenceConfig | None = None  # None: the master never goes silent on purpose


class CanopenEstopInputConfig(Strict):
    """``hal.canopen.estop_input``: an e-stop circuit wired to a digital input of the drives, read in
    every cycle from 0x60FD (digital inputs, mapped into TPDO2 beside the statusword).  A software
    e-stop: the hardwired circuit (STO or the contactor) must stop the drives without it (README)."""

    # The 0x60FD bit (CiA 402: 0-15 are the profile's own, limit and home switches and interlock;
    # 16-31 are the vendor's, where drives put their general-purpose inputs).
    bit: Annotated[int, Field(ge=0, le=31)] = 16
    # true: an NC contact, the bit is 1 while the circuit is closed; 0 (pressed or a broken wire) stops.
    normally_closed: bool = True
    # The axes whose drive has the circuit on its input; any one of them reporting it stops all.
    axes: Annotated[list[Annotated[int, Field(ge=0, le=2)]], Field(min_length=1, max_length=3)] = [0, 1, 2]

    @model_validator(mode="after")
    def _distinct(self) -> CanopenEstopInputConfig:
        if len(set(self.axes)) != len(self.axes):
            raise ValueError(f"axes: {self.axes} must not repeat an axis")
        return self


class CanopenConfig(Strict):
    """``hal.canopen``: three CiA 402 drives in cyclic synchronous torque mode on one CAN bus."""

    interface: Annotated[str, Field(pattern=r"^[a-z0-9_]{1,32}$")] = "socketcan"  # python-can interface name
    channel: Annotated[str, Field(min_length=1, max_length=64)] = "can0"
    bitrate_bit_s: Literal[10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000] = 1_000_000
    node_ids: Annotated[list[Annotated[int, Field(ge=1, le=127)]], Field(min_length=3, max_length=3)] = [1, 2, 3]
    # The drives' EDS, relative to this config file; None: arcsync's generic CiA 402 EDS.
    eds_file: Annotated[str, Field(min_length=1)] | None = None
    units: CanopenUnitsConfig
    heartbeat_period_s: Annotated[float, Field(ge=0.01, le=10.0, allow_inf_nan=False)] = 0.1
    tpdo_deadline_fraction: Annotated[float, Field(ge=0.2, le=0.95, allow_inf_nan=False)] = 0.9
    # Late-TPDO cycles in a row that make the tpdo_timeout fault.  10 (20 ms blind at 500 Hz): a late
    # cycle runs the controller on position + velocity·Ts, off by ½·a·t² after t blind, 0.04 mm at
    # the reference move's 188 mm/s² after 20 ms; this shared host showed runs of 4 in 20 s.
    late_tpdo_cycles_to_fault: Annotated[int, Field(ge=1, le=1000)] = 10
    sdo_timeout_s: Annotated[float, Field(gt=0, le=5.0, allow_inf_nan=False)] = 0.3
    state_change_timeout_s: Annotated[float, Field(ge=0.01, le=10.0, allow_inf_nan=False)] = 0.5
    # The master's own heartbeat (COB-ID 0x700 + master_node_id) every master_heartbeat_ms; each drive
    # is told (0x1016) to take the master as lost after consumer_heartbeat_ms without one, or without
    # a SYNC while it is enabled, and then to quick-stop (0x6007 = 3) at quick_stop_deceleration_mm_s2 (0x6085).
    master_node_id: Annotated[int, Field(ge=1, le=127)] = 127
    master_heartbeat_ms: Annotated[int, Field(ge=5, le=5000)] = 20
    consumer_heartbeat_ms: Annotated[int, Field(ge=20, le=30000)] = 100
    quick_stop_deceleration_mm_s2: Annotated[float, Field(gt=0, le=100_000, allow_inf_nan=False)] = 1000.0
    estop_input: CanopenEstopInputConfig | None = None  # None: no e-stop input wired to the drives
    emulate: bool = False  # true: start three emulated drives in the loop process
    emulator: CanopenEmulatorConfig = CanopenEmulatorConfig()

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        if isinstance(data, dict) and "max_consecutive_late" in data:
            raise ValueError(
                f"max_consecutive_late: {data['max_consecutive_late']!r}: renamed "
                "late_tpdo_cycles_to_fault, the late cycles in a row that make the fault "
                "(= max_consecutive_late + 1)"
            )
        return data

    @model_validator(mode="after")
    def _consistent(self) -> CanopenConfig:
        if len(set(self.node_ids)) != len(self.node_ids):
            raise ValueError(f"node_ids: {self.node_ids} must be three different node ids")
        if self.emulate and self.interface != "virtual":
            raise ValueError(
                f"emulate: true needs interface 'virtual' (python-can's in-process bus), not {self.interface!r}"
            )
        if abs(self.heartbeat_period_s * 1000 - round(self.heartbeat_period_s * 1000)) > 1e-6:
            raise ValueError(f"heartbeat_period_s: {self.heartbeat_period_s} must be a whole number of ms (0x1017)")
        if self.master_node_id in self.node_ids:
            raise ValueError(
                f"master_node_id: {self.master_node_id} must differ from the drives' node_ids {self.node_ids}"
            )
        if self.consumer_heartbeat_ms < 2 * self.master_heartbeat_ms:
            raise ValueError(
                f"consumer_heartbeat_ms: {self.consumer_heartbeat_ms} must be at least 2 × "
                f"master_heartbeat_ms = {2 * self.master_heartbeat_ms} ms (one late heartbeat "
                "must not stop the drives)"
            )
        if self.emulator.master_silence is not None and not self.emulate:
            raise ValueError("emulator.master_silence: needs emulate: true (a test of the emulated drives)")
        return self


class HalConfig(Strict):
    kind: Literal["sim", "canopen"] = "sim"
    canopen: CanopenConfig | None = None

    @model_validator(mode="after")
    def _section(self) -> HalConfig:
        if self.kind == "canopen" and self.canopen is None:
            raise ValueError("canopen: kind canopen needs a hal.canopen section (interface, channel, node_ids, units)")
        return self


class LoopConfig(Strict):
    controller: Literal["pid", "ac", "arc"] = "arc"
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
    plot_hz: Annotated[float, Field(ge=1, le=30, allow_inf_nan=False)] = 10.0
    plot_window_s: Annotated[float, Field(ge=0.5, le=10, allow_inf_nan=False)] = 5.0
    plot_points: Annotated[int, Field(ge=50, le=2000)] = 250
    stage_spacing_mm: Positive = 60.0  # distance between the three stages in the 3D view
    jog_velocity_mm_s: Positive = 10.0  # speed of the console's hold-to-jog buttons
    jog_deadman_s: Annotated[float, Field(ge=0.05, le=2, allow_inf_nan=False)] = 0.3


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


class ServerConfig(Strict):
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    data_dir: str = "data"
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


class ArcsyncConfig(Strict):
    """The whole file."""

    sample_period_s: Annotated[float, Field(gt=0, le=1.0, allow_inf_nan=False)] = 1e-3
    observe_s: Positive
    seed: Annotated[int, Field(ge=0)] = 0
    plant: PlantConfig
    trajectory: TrajectoryConfig
    velocity_estimator: EstimatorConfig = EstimatorConfig()
    controllers: ControllersConfig
    hal: HalConfig = HalConfig()
    sim: SimConfig = SimConfig()
    loop: LoopConfig = LoopConfig()
    safety: SafetyConfig = SafetyConfig()
    server: ServerConfig = ServerConfig()
    storage: StorageConfig = StorageConfig()

    @model_validator(mode="after")
    def _estop_below_loop(self) -> ArcsyncConfig:
        e, loop = self.server.estop.realtime_priority, self.loop.realtime_priority
        if e > 0 and loop > 0 and e >= loop:
            raise ValueError(
                f"server.estop.realtime_priority: {e} must be below loop.realtime_priority {loop} "
                "(the listener must never preempt the loop)"
            )
        return self

    @model_validator(mode="after")
    def _torque_range(self) -> ArcsyncConfig:
        c = self.hal.canopen
        if c is not None:
            peak = self.plant.command_limit_v * c.units.torque_per_mille_per_v
            if peak > 32767:
                raise ValueError(
                    f"hal.canopen.units.torque_per_mille_per_v: {c.units.torque_per_mille_per_v} makes "
                    f"the command limit {self.plant.command_limit_v} V {peak:.0f} ‰, beyond 0x6071's "
                    "INT16 range (32767)"
                )
        return self


def _format_loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out


def _describe(error: ValidationError, source: str) -> str:
    lines = []
    for item in error.errors():
        loc = tuple(p for p in item["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        where = _format_loc(loc) or "(top level)"
        value = item.get("input")
        shown = "" if item["type"] == "missing" else f" {value!r}:"
        msg = item["msg"].removeprefix("Value error, ")
        lines.append(f"{source}: {where}:{shown} {msg}")
    return "\n".join(lines)


def parse_config(data: Any, source: str = "<config>") -> ArcsyncConfig:
    """Validate an already-loaded mapping; raise ConfigError naming path, value and bound."""
    try:
        return ArcsyncConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_describe(exc, source)) from None


def load_config(path: Path | str) -> ArcsyncConfig:
    """Read and validate a YAML config file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the config: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: the top level must be a mapping of keys, got {type(data).__name__}")
    return parse_config(data, str(p))


def plant_params(cfg: ArcsyncConfig) -> PlantParams:
    """The core's plant parameters from the config."""
    p = cfg.plant
    load = np.asarray(p.load_scale)
    mm_per_count = 0.0 if p.encoder_counts_per_rev == 0 else 2 * np.pi * p.roller_radius_mm / p.encoder_counts_per_rev
    return PlantParams(
        theta1_nominal_v_s2_mm=p.theta1_nominal_v_s2_mm * load,
        theta2_nominal_v_s_mm=p.theta2_nominal_v_s_mm * load,
        theta_draw_range=(p.theta_draw_range[0], p.theta_draw_range[1]),
        coulomb_range_v=(p.coulomb_range_v[0], p.coulomb_range_v[1]),
        static_ratio=p.static_ratio,
        stribeck_velocity_mm_s=p.stribeck_velocity_mm_s,
        encoder_mm_per_count=mm_per_count,
        command_limit_v=p.command_limit_v,
        dac_bits=p.dac_bits,
        substeps=p.substeps,
        position_noise_mm=p.position_noise_mm,
        disturbance_amplitude_v=p.disturbance.amplitude_v,
        disturbance_frequency_hz=p.disturbance.frequency_hz,
        load_changes=tuple(LoadChange(**c.model_dump()) for c in p.load_changes),
    )


def trajectory(cfg: ArcsyncConfig) -> Move | MoveSequence:
    t = cfg.trajectory
    if t.back_and_forth is not None:
        b = t.back_and_forth
        return back_and_forth(b.distance_mm, b.move_s, b.dwell_s, b.repeats, t.profile)
    return plan_move(
        t.start_mm,
        t.targets_mm,
        t.profile,
        duration_s=t.duration_s,
        max_velocity_mm_s=t.max_velocity_mm_s,
        max_acceleration_mm_s2=t.max_acceleration_mm_s2,
        max_jerk_mm_s3=t.max_jerk_mm_s3,
    )


def scenario(cfg: ArcsyncConfig) -> Scenario:
    """The core's scenario (plant, reference, period, estimator) from the config."""
    e = cfg.velocity_estimator
    return Scenario(
        plant_params(cfg),
        trajectory(cfg),
        cfg.sample_period_s,
        cfg.observe_s,
        VelocityEstimator(e.kind, e.cutoff_hz, e.bandwidth_hz, e.use_reference_acceleration),
    )


def controller(cfg: ArcsyncConfig, kind: ControllerKind) -> AnyController:
    """The controller of ``kind`` with the config's gains."""
    c = cfg.controllers
    limit = cfg.plant.command_limit_v
    if kind == "pid":
        pid = c.pid
        return PidController(
            np.asarray(pid.kp_v_mm),
            np.asarray(pid.ki_v_mm_s),
            np.asarray(pid.kd_v_s_mm),
            np.asarray(pid.ks_v_mm),
            limit,
        )
    est = c.estimates
    boxes = (est.theta1_v_s2_mm, est.theta2_v_s_mm, est.d_v)

    def columns(field: str) -> np.ndarray:
        return np.stack([np.asarray(getattr(b, field)) for b in boxes], axis=-1)

    a = c.ac if kind == "ac" else c.arc
    gamma = np.stack([a.gamma_theta1, a.gamma_theta2, a.gamma_d], axis=-1)
    if isinstance(a, ArcConfig):
        epsilon = np.stack([a.epsilon_theta1, a.epsilon_theta2, a.epsilon_d], axis=-1)
    else:
        epsilon = np.ones((3, 3))  # unused: AC has no robust term
    robust = kind == "arc"
    return AdaptiveController(
        np.asarray(c.sync.kp_1_s),
        np.asarray(c.sync.ks_1_s),
        np.asarray(a.k_v_s_mm),
        gamma,
        columns("min"),
        columns("max"),
        columns("initial"),
        epsilon,
        robust=robust,
        projection=robust,
        command_limit_v=limit,
        kind=kind,
    )


def build(path: Path | str) -> tuple[ArcsyncConfig, Scenario, dict[ControllerKind, AnyController]]:
    """Load a config and build its scenario and all three controllers; ConfigError on any fault."""
    cfg = load_config(path)
    try:
        return cfg, scenario(cfg), {k: controller(cfg, k) for k in ("pid", "ac", "arc")}
    except ArcsyncError as exc:
        raise ConfigError(f"{path}: {exc}") from None
