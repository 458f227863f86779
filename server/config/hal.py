"""The HAL's sections: ``hal`` (which HAL, and the CANopen drives' settings) and ``sim``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field, model_validator

from server.config.fields import Finite, NonNegative, Strict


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
    # Late-TPDO cycles in a row of one drive that make the tpdo_timeout fault.  10 (20 ms blind at 500 Hz): a late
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


HAL_FACTORIES: dict[str, str] = {
    "sim": "server.hal.sim:open_sim_hal",
    "canopen": "server.hal.canopen.factory:open_canopen_hal",
}
"""The HAL registry: every ``hal.kind`` there is, one line each, and where its factory lives
(``module:function``, resolved by :mod:`server.hal.registry` when the loop brings the HAL up).

It is kept here, as names, so that the config (a leaf) can refuse an unknown kind when the file
is loaded without importing any HAL; a HAL is one module and one line here."""

if TYPE_CHECKING:
    HalKind = str
else:
    # A Literal of the registered kinds, so that pydantic's refusal lists them.
    HalKind = Literal[tuple(HAL_FACTORIES)]


class HalConfig(Strict):
    kind: HalKind = "sim"
    canopen: CanopenConfig | None = None

    @model_validator(mode="after")
    def _section(self) -> HalConfig:
        if self.kind == "canopen" and self.canopen is None:
            raise ValueError("canopen: kind canopen needs a hal.canopen section (interface, channel, node_ids, units)")
        return self
