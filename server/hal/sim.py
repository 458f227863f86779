"""The simulated HAL: one trial of the core plant, stepped once per loop period, with fault injection.

The plant is :mod:`arcsync_core.plant` unchanged: ``write(tick, command)`` passes the command
through the DAC model and advances the true state by one sample period; ``read(tick)`` returns
what the encoder reads of the true position.  Both the measurement-noise stream and the order of
calls mirror :func:`arcsync_core.simulate.simulate`, so replaying a simulated run's drive through
this HAL (read → write, once per tick) reproduces its measured positions bit for bit.

Faults (``FAULT_KINDS``) are either timed (``FaultSpec.at_s``: active from the first tick with
``tick * sample_period_s >= at_s``) or injected on demand with :meth:`SimHal.inject`:

* ``feedback_loss``: ``read`` raises :class:`HalFault` (code ``feedback_loss``).
* ``encoder_jump``: one axis's reading is offset by ``jump_mm`` from then on (a lost/extra count
  burst); the true position is untouched.
* ``stuck_axis``: one axis is mechanically seized: its position is frozen and its velocity 0
  whatever the command.
* ``drive_fault``: the HAL latches ``FAULT``: 0 V is applied, ``write`` and ``enable`` raise.
* ``estop_input``: the e-stop input goes active (someone pressed the button):
  :meth:`SimHal.estop_input` is True until an ``estop_release`` (pulled back out).  Not a fault of
  the HAL; the machine acts on it every period (``Machine.cycle``).

``reset()`` clears feedback loss and drive faults; an encoder jump and a stuck axis are physical
and persist.  Time is only what the loop passes as ``tick``: this module never reads a clock.

Units: positions mm, velocities mm/s, commands and drives V; per-axis vectors have shape (3,).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from arcsync_core.errors import ParameterError
from arcsync_core.kernel.sim_kernel import N_WORK, sim_write
from arcsync_core.plant import (
    N_AXES,
    FloatArray,
    PlantParams,
    PlantState,
    PlantTruth,
    disturbance_v,
    encoder_read,
    load_scales,
    trial_truth,
)
from server.config import ArcsyncConfig
from server.hal.base import HalBase, HalFault, HalInfo, HalState

# software_error: the next read raises a plain RuntimeError, once: a stand-in for a bug anywhere
# in the period, so that the loop's last line of defence (trip loop_error) can be tested.
FaultKind = Literal[
    "feedback_loss", "encoder_jump", "stuck_axis", "drive_fault", "software_error", "estop_input", "estop_release"
]
FAULT_KINDS: tuple[FaultKind, ...] = get_args(FaultKind)

# Kinds that concern one axis and make no sense without it.
_NEEDS_AXIS: frozenset[str] = frozenset({"encoder_jump", "stuck_axis"})
# Kinds that reset() clears; the others model physical damage that a reset cannot undo.
_RESETTABLE: frozenset[str] = frozenset({"feedback_loss", "drive_fault"})


@dataclass(frozen=True)
class FaultSpec:
    """One fault to inject: what, on which axis, from when.

    ``axis`` is 0-2, required for ``encoder_jump`` and ``stuck_axis``; ``drive_fault`` defaults to
    axis 0 (a drive is always some axis's); ``feedback_loss`` with None concerns the whole machine.
    ``at_s`` [s] is the loop time from which the fault is active (``tick * sample_period_s >= at_s``);
    None means it never triggers by itself (only through :meth:`SimHal.inject`).
    ``jump_mm`` [mm] is the offset an ``encoder_jump`` adds to its axis's reading.
    Invalid values raise :class:`ParameterError` naming the field, the value and the bound.
    """

    kind: FaultKind
    axis: int | None = None
    at_s: float | None = None
    jump_mm: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ParameterError(f"fault.kind: {self.kind!r} must be one of {', '.join(FAULT_KINDS)}")
        if self.axis is None:
            if self.kind in _NEEDS_AXIS:
                raise ParameterError(f"fault.axis: None must be an axis in [0, {N_AXES - 1}] for {self.kind}")
            if self.kind == "drive_fault":
                object.__setattr__(self, "axis", 0)
        elif isinstance(self.axis, bool) or not isinstance(self.axis, int | np.integer):
            raise ParameterError(f"fault.axis: {self.axis!r} must be an integer in [0, {N_AXES - 1}]")
        elif not 0 <= self.axis < N_AXES:
            raise ParameterError(f"fault.axis: {self.axis} must be in [0, {N_AXES - 1}]")
        else:
            # A numpy integer would otherwise leak into HalFault.axis and JSON telemetry.
            object.__setattr__(self, "axis", int(self.axis))
        if self.at_s is not None and not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise ParameterError(f"fault.at_s: {self.at_s} must be finite and >= 0 (or None: on demand only)")
        if not math.isfinite(self.jump_mm):
            raise ParameterError(f"fault.jump_mm: {self.jump_mm} must be finite")

    def label(self) -> str:
        """A short name for telemetry, e.g. ``stuck_axis:axis2`` or ``feedback_loss``."""
        if self.axis is None:
            return self.kind
        if self.kind == "encoder_jump":
            return f"{self.kind}:axis{self.axis}:{self.jump_mm:+g}mm"
        return f"{self.kind}:axis{self.axis}"


_NO_DISTURBANCE = np.zeros(N_AXES)
"""The disturbance of a plant without one [V] (the compiled write only reads it)."""


def _check_tick(tick: int) -> None:
    if tick < 0:
        raise ParameterError(f"tick: {tick} must be >= 0")


class SimHal(HalBase):
    """One simulated trial of three axes behind the :class:`server.hal.base.Hal` interface.

    ``truth`` must hold exactly one trial (shape ``(1, 3)`` per parameter).  ``sample_period_s``
    [s] is the loop period the plant is advanced by on each ``write``.  ``seed`` seeds the
    measurement noise as ``default_rng([seed, 1])``, the stream ``simulate()`` uses.  ``start_mm``
    [mm], shape (3,), is the initial position at rest (default 0).  The HAL starts DISABLED.
    """

    can_inject = True  # every FAULT_KINDS kind, on demand (no options)

    def __init__(
        self,
        plant: PlantParams,
        truth: PlantTruth,
        sample_period_s: float,
        *,
        faults: tuple[FaultSpec, ...] = (),
        seed: int = 0,
        start_mm: FloatArray | None = None,
        command_lag_cycles: int = 0,
    ) -> None:
        if truth.n_trials != 1:
            raise ParameterError(f"truth: has {truth.n_trials} trials, must be 1 (use PlantTruth.trial)")
        if not (math.isfinite(sample_period_s) and 0 < sample_period_s <= 1.0):
            raise ParameterError(f"sample_period_s: {sample_period_s} must be in (0, 1]")
        if seed < 0:
            raise ParameterError(f"seed: {seed} must be >= 0")
        for spec in faults:
            if not isinstance(spec, FaultSpec):
                raise ParameterError(f"faults: {spec!r} must be a FaultSpec")
        start = np.zeros(N_AXES) if start_mm is None else np.asarray(start_mm, dtype=np.float64)
        if start.shape != (N_AXES,) or not np.all(np.isfinite(start)):
            raise ParameterError(f"start_mm: {start.tolist()} must be {N_AXES} finite values")
        self._plant = plant
        self._truth = truth
        self._dt = float(sample_period_s)
        self._seed = seed
        # The same stream simulate() draws its measurement noise from, one draw of (1, 3) per read.
        self._noise_rng = np.random.default_rng([seed, 1])
        self._state = PlantState.at_rest(1, start)
        self._drive = np.zeros((1, N_AXES))
        if command_lag_cycles not in (0, 1):
            raise ParameterError(f"command_lag_cycles: {command_lag_cycles} must be 0 or 1")
        self.command_lag_cycles = command_lag_cycles
        """Periods between a write and the drive applying it: 0 (at once), or 1 as a CiA 402 drive
        takes a synchronous RPDO at the next SYNC, for comparing the two on the same plant."""
        self._next_drive = np.zeros((1, N_AXES))
        # Timed faults not yet triggered; a spec leaves this list once it triggers, so clearing it
        # with reset() cannot make it trigger again on the next tick.
        self._pending: list[FaultSpec] = [f for f in faults if f.at_s is not None]
        self._armed: tuple[FaultSpec, ...] = tuple(f for f in faults if f.at_s is None)
        self._active: list[FaultSpec] = []
        self._enabled = False
        self._closed = False
        self._dac_step_v = plant.dac_step_v
        # The compiled write's scratch, and which axes are seized (1.0), all of this HAL's own.
        self._stuck = np.zeros(N_AXES)
        self._lag = np.zeros((N_AXES, 4))
        self._work = np.zeros((N_WORK, N_AXES))
        self._slow = np.zeros(N_AXES)

    @classmethod
    def from_seed(
        cls,
        plant: PlantParams,
        sample_period_s: float,
        seed: int,
        *,
        trial: int = 0,
        n_trials: int | None = None,
        faults: tuple[FaultSpec, ...] = (),
        start_mm: FloatArray | None = None,
        command_lag_cycles: int = 0,
    ) -> SimHal:
        """The plant of trial ``trial`` of ``simulate(scenario, ctrl, n_trials, seed)``
        (:func:`arcsync_core.plant.trial_truth`; ``n_trials`` defaults to ``trial + 1``).
        The measurement noise matches ``simulate``'s only for a one-trial run.
        """
        truth = trial_truth(plant, seed, trial, n_trials)
        return cls(
            plant,
            truth,
            sample_period_s,
            faults=faults,
            seed=seed,
            start_mm=start_mm,
            command_lag_cycles=command_lag_cycles,
        )

    # --- Hal interface -------------------------------------------------------------------

    @property
    def info(self) -> HalInfo:
        t = self._truth
        description = (
            f"simulated 3-axis plant, seed {self._seed}, Ts {self._dt * 1e3:g} ms, "
            f"θ1 {np.array2string(t.theta1_v_s2_mm[0], precision=5)} V·s²/mm, "
            f"θ2 {np.array2string(t.theta2_v_s_mm[0], precision=4)} V·s/mm, "
            f"Coulomb {np.array2string(t.coulomb_v[0], precision=3)} V"
        )
        return HalInfo(kind="sim", description=description)

    @property
    def state(self) -> HalState:
        if self._drive_fault() is not None:
            return HalState.FAULT
        return HalState.ENABLED if self._enabled else HalState.DISABLED

    def read(self, tick: int) -> FloatArray:
        """Measured positions [mm], shape (3,): the encoder's reading plus any encoder jumps.

        Raises :class:`HalFault` ``feedback_loss`` while feedback loss is active.
        """
        self._check_open()
        _check_tick(tick)
        self._trigger(tick)
        # Draw the noise even when the read fails so that the reading at a given tick does not
        # depend on whether earlier reads failed.
        measured: FloatArray = encoder_read(self._plant, self._state.position_mm, self._noise_rng)[0]
        for fault in self._active:
            if fault.kind == "software_error":
                self._active.remove(fault)
                raise RuntimeError(f"sim HAL: injected software error at tick {tick}")
        for fault in self._active:
            if fault.kind == "feedback_loss":
                where = "all axes" if fault.axis is None else f"axis {fault.axis}"
                raise HalFault("feedback_loss", f"{where}: encoder feedback lost at tick {tick}", fault.axis)
        for fault in self._active:
            if fault.kind == "encoder_jump" and fault.axis is not None:
                measured[fault.axis] += fault.jump_mm
        return measured

    def write(self, tick: int, command_v: FloatArray) -> None:
        """Apply ``command_v`` [V], shape (3,), through the DAC and advance the plant one period.

        Disabled or faulted, 0 V is applied instead (the plant still advances: time passes and
        the axes coast).  With a drive fault active this then raises :class:`HalFault`
        ``drive_fault`` naming the axis.  A stuck axis keeps its position whatever the drive.
        The DAC, the lag and the plant are one compiled call
        (:func:`arcsync_core.kernel.sim_kernel.sim_write`) on this HAL's own arrays.
        """
        self._check_open()
        _check_tick(tick)
        command = np.asarray(command_v, dtype=np.float64)
        if command.shape != (N_AXES,):
            raise ParameterError(f"command_v: {command.tolist()} must be {N_AXES} finite values")
        if self._pending:
            # Refuse before a timed fault triggers (the compiled write refuses only after it).
            # (Per element in Python: three floats check faster than numpy's isfinite and all.)
            if not all(map(math.isfinite, command.tolist())):
                raise ParameterError(f"command_v: {command.tolist()} must be {N_AXES} finite values")
            self._trigger(tick)
        fault = self._drive_fault() if self._active else None
        s1, s2 = load_scales(self._plant, tick * self._dt)
        disturbance = disturbance_v(self._plant, tick * self._dt)
        state = self._state
        # DAC, lag and plant in one compiled call, in place on this HAL's arrays; a NaN is
        # refused before it touches the drive (through the DAC model it would poison the state).
        written = sim_write(
            command,
            self._enabled and fault is None,
            self.command_lag_cycles != 0,
            self._plant.command_limit_v,
            self._dac_step_v,
            self._drive,
            self._next_drive,
            state.position_mm,
            state.velocity_mm_s,
            self._truth.packed,
            s1,
            s2,
            _NO_DISTURBANCE if isinstance(disturbance, float) else disturbance,
            self._plant.kernel_constants,
            self._dt,
            self._stuck,
            self._lag,
            self._work,
            self._slow,
        )
        if not written:
            raise ParameterError(f"command_v: {command.tolist()} must be {N_AXES} finite values")
        if fault is not None:
            raise HalFault("drive_fault", f"axis {fault.axis}: drive fault, output held at 0 V", fault.axis)

    def enable(self) -> None:
        """Power the drives; :class:`HalFault` ``drive_fault`` while a drive fault is active."""
        self._check_open()
        fault = self._drive_fault()
        if fault is not None:
            message = f"axis {fault.axis}: drive fault is active, reset before enabling"
            raise HalFault("drive_fault", message, fault.axis)
        self._enabled = True

    def disable(self) -> None:
        """0 V on every axis and DISABLED (a FAULT stays until reset); always succeeds."""
        self._enabled = False
        self._drive = np.zeros((1, N_AXES))
        self._next_drive = np.zeros((1, N_AXES))

    def reset(self) -> None:
        """Clear feedback loss and drive faults (triggered or injected); leaves the drives DISABLED.

        Encoder jumps and stuck axes persist; timed faults that have not triggered yet still will.
        """
        self._check_open()
        self._active = [f for f in self._active if f.kind not in _RESETTABLE]
        self.disable()

    def close(self) -> None:
        """Disable and release the HAL; every later call but ``disable``/``close`` raises."""
        self.disable()
        self._closed = True

    # --- fault injection and inspection --------------------------------------------------

    def inject(self, kind: str, axis: int | None = None, jump_mm: float = 1.0, **options: int | None) -> None:
        """Make a fault active now; arguments are validated as in :class:`FaultSpec` (no options)."""
        self._check_open()
        if options:
            raise ParameterError(f"faults: {', '.join(options)}: this HAL's faults take no such option")
        if kind not in FAULT_KINDS:
            raise ParameterError(f"fault.kind: {kind!r} must be one of {', '.join(FAULT_KINDS)}")
        self._activate(FaultSpec(kind, axis, None, jump_mm))

    def estop_input(self) -> bool:
        """Whether the e-stop input is active (pressed, or its circuit open)."""
        # Asked every period: with no fault active (the usual case) it makes no generator.
        return bool(self._active) and any(f.kind == "estop_input" for f in self._active)

    def press_estop(self) -> None:
        """Press the e-stop button: the input is active from the next read on, until released."""
        self.inject("estop_input")

    def release_estop(self) -> None:
        """Pull the e-stop button back out (the machine stays latched until its own reset)."""
        self.inject("estop_release")

    @property
    def armed_faults(self) -> tuple[FaultSpec, ...]:
        """The constructor's specs with ``at_s`` None: declared, but only :meth:`inject` starts them."""
        return self._armed

    @property
    def active_faults(self) -> tuple[str, ...]:
        """Labels of the active faults in the order they started (see :meth:`FaultSpec.label`)."""
        return tuple(f.label() for f in self._active)

    @property
    def true_position_mm(self) -> FloatArray:
        """The plant's true position [mm], shape (3,) (a copy)."""
        out: FloatArray = self._state.position_mm[0].copy()
        return out

    @property
    def true_velocity_mm_s(self) -> FloatArray:
        """The plant's true velocity [mm/s], shape (3,) (a copy)."""
        out: FloatArray = self._state.velocity_mm_s[0].copy()
        return out

    @property
    def last_drive_v(self) -> FloatArray:
        """What the DAC put out on the last write [V], shape (3,); 0 after disable/reset."""
        out: FloatArray = self._drive[0].copy()
        return out

    @property
    def truth(self) -> PlantTruth:
        """This trial's true parameters, shape ``(1, 3)`` each."""
        return self._truth

    @property
    def sample_period_s(self) -> float:
        return self._dt

    # --- internals -----------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise HalFault("closed", "the simulated HAL is closed")

    def _trigger(self, tick: int) -> None:
        """Start every timed fault whose time has come at ``tick``."""
        if not self._pending:
            return
        t_s = tick * self._dt
        due = [f for f in self._pending if f.at_s is not None and t_s >= f.at_s]
        if due:
            self._pending = [f for f in self._pending if f.at_s is not None and t_s < f.at_s]
            for fault in due:
                self._activate(fault)

    def _activate(self, fault: FaultSpec) -> None:
        if fault.kind == "estop_release":
            self._active = [f for f in self._active if f.kind != "estop_input"]
            return
        if fault.kind == "estop_input" and self.estop_input():
            return  # pressed twice is pressed
        self._active.append(fault)
        if fault.kind == "drive_fault":
            # The drive drops out; after reset() it must be enabled again explicitly.
            self._enabled = False
            self._drive = np.zeros((1, N_AXES))
        elif fault.kind == "stuck_axis" and fault.axis is not None:
            # Seized from this instant: it holds the position it has now, at rest.
            velocity = self._state.velocity_mm_s.copy()
            velocity[0, fault.axis] = 0.0
            self._state = PlantState(self._state.position_mm.copy(), velocity)
            self._stuck[fault.axis] = 1.0

    def _drive_fault(self) -> FaultSpec | None:
        return next((f for f in self._active if f.kind == "drive_fault"), None)


def open_sim_hal(cfg: ArcsyncConfig, config_path: str, plant: PlantParams, start_mm: FloatArray) -> SimHal:
    """The sim HAL's registry entry: trial ``sim.trial`` of seed ``sim.seed``, at rest at
    ``start_mm`` [mm], (3,), with the config's timed faults and command lag."""
    faults = tuple(FaultSpec(f.kind, f.axis, f.at_s, f.jump_mm) for f in cfg.sim.faults)
    return SimHal.from_seed(
        plant,
        cfg.sample_period_s,
        cfg.sim.seed,
        trial=cfg.sim.trial,
        faults=faults,
        start_mm=start_mm,
        command_lag_cycles=cfg.sim.command_lag_cycles,
    )
