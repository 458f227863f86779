"""CiA 402 vocabulary shared by the master HAL and the drive emulator: states, words, EMCY texts.

The drive's power state machine (CiA 402 "device control") is decoded from the statusword
(0x6041) and commanded through the controlword (0x6040).  Both sides use the same tables here so
that a change of meaning cannot drift between them.  Nothing in this module touches a bus.
"""

from __future__ import annotations

from enum import StrEnum


class DriveState(StrEnum):
    """The CiA 402 power states, as the statusword reports them."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"
    UNKNOWN = "unknown"


# Statusword (mask, value) per state: bits 0-3 ready/switched on/enabled/fault, 5 quick stop,
# 6 switch on disabled.  States whose quick-stop bit is "don't care" use the narrower mask.
_STATUS_PATTERNS: tuple[tuple[int, int, DriveState], ...] = (
    (0x4F, 0x00, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, DriveState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, DriveState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, DriveState.SWITCHED_ON),
    (0x6F, 0x27, DriveState.OPERATION_ENABLED),
    (0x6F, 0x07, DriveState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, DriveState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, DriveState.FAULT),
)

# The statusword a drive reports in each state (bit 4 "voltage enabled" and bit 9 "remote"
# set where a drive under fieldbus control sets them).
STATUSWORD_OF: dict[DriveState, int] = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0240,
    DriveState.READY_TO_SWITCH_ON: 0x0231,
    DriveState.SWITCHED_ON: 0x0233,
    DriveState.OPERATION_ENABLED: 0x0237,
    DriveState.QUICK_STOP_ACTIVE: 0x0217,
    DriveState.FAULT_REACTION_ACTIVE: 0x021F,
    DriveState.FAULT: 0x0218,
}

STATUS_FAULT_BIT = 0x0008

# Controlword commands (CiA 402 table "device control commands"): bits 0 switch on, 1 enable
# voltage, 2 quick stop (active low), 3 enable operation, 7 fault reset (rising edge).
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080

MODE_CYCLIC_SYNC_TORQUE = 10
"""Mode of operation 0x6060 for cyclic synchronous torque (CST)."""
DEVICE_PROFILE_402 = 402
"""The low 16 bits of the device type 0x1000 of a drive that follows CiA 402."""

# Abort connection option code 0x6007 (CiA 402): what a drive does when it loses its master
# (heartbeat or life guarding, bus off) while in operation enabled.
ABORT_NO_ACTION = 0
ABORT_FAULT = 1
ABORT_DISABLE_VOLTAGE = 2
ABORT_QUICK_STOP = 3

EMCY_HEARTBEAT = 0x8130
"""EMCY of a heartbeat consumer that lost its producer (CiA 301 "life guard or heartbeat error")."""
EMCY_SYNC_LOST = 0x8100
"""EMCY of a drive whose SYNC stopped (CiA 301 has no code of its own for it: "communication")."""
EMCY_REGISTER_COMMUNICATION = 0x11
"""Error register 0x1001 of a communication error: bit 0 generic, bit 4 communication."""


def decode_state(statusword: int) -> DriveState:
    """The power state a statusword reports (``UNKNOWN`` for a pattern CiA 402 does not define)."""
    for mask, value, state in _STATUS_PATTERNS:
        if statusword & mask == value:
            return state
    return DriveState.UNKNOWN


def next_state(state: DriveState, controlword: int, previous_controlword: int) -> DriveState:
    """The drive side: where ``controlword`` takes a drive in ``state`` (CiA 402 transitions).

    Fault reset acts on the rising edge of bit 7 only, so it needs ``previous_controlword``.
    Transitions out of FAULT REACTION ACTIVE are the drive's own (it enters FAULT by itself).
    """
    if state is DriveState.FAULT:
        rising_reset = controlword & CW_FAULT_RESET and not previous_controlword & CW_FAULT_RESET
        return DriveState.SWITCH_ON_DISABLED if rising_reset else state
    if state in (DriveState.FAULT_REACTION_ACTIVE, DriveState.NOT_READY_TO_SWITCH_ON):
        return state
    if controlword & CW_FAULT_RESET:
        return state  # a reset request outside FAULT is ignored while bit 7 stays set
    if controlword & 0x02 == 0:  # disable voltage: from every powered state
        return DriveState.SWITCH_ON_DISABLED
    if controlword & 0x06 == 0x02:  # quick stop
        if state is DriveState.OPERATION_ENABLED:
            return DriveState.QUICK_STOP_ACTIVE
        return DriveState.SWITCH_ON_DISABLED
    low = controlword & 0x0F
    if state is DriveState.QUICK_STOP_ACTIVE:
        return DriveState.SWITCH_ON_DISABLED  # the quick stop completes at once (zero torque)
    if low & 0x07 == CW_SHUTDOWN:
        return DriveState.READY_TO_SWITCH_ON  # from every powered state (transitions 2, 6, 8)
    if low == CW_SWITCH_ON:
        if state in (DriveState.READY_TO_SWITCH_ON, DriveState.OPERATION_ENABLED, DriveState.SWITCHED_ON):
            return DriveState.SWITCHED_ON
        return state
    if low == CW_ENABLE_OPERATION:
        if state in (DriveState.SWITCHED_ON, DriveState.OPERATION_ENABLED):
            return DriveState.OPERATION_ENABLED
        if state is DriveState.READY_TO_SWITCH_ON:
            return DriveState.SWITCHED_ON  # switch on first; enable takes the next cycle
        return state
    return state


def controlword_toward(state: DriveState, target: DriveState) -> int:
    """The master side: the controlword that moves a drive in ``state`` one step toward ``target``.

    ``target`` is OPERATION_ENABLED (enable), SWITCHED_ON (disable) or SWITCH_ON_DISABLED.  In
    FAULT this is the fault-reset command; callers send a word without bit 7 first so that
    the drive sees a rising edge.
    """
    if state is DriveState.FAULT:
        return CW_FAULT_RESET
    if target is DriveState.SWITCH_ON_DISABLED:
        return CW_DISABLE_VOLTAGE
    if target is DriveState.SWITCHED_ON:
        if state in (DriveState.SWITCH_ON_DISABLED, DriveState.NOT_READY_TO_SWITCH_ON):
            return CW_SHUTDOWN
        return CW_SWITCH_ON
    # OPERATION_ENABLED
    if state in (DriveState.SWITCH_ON_DISABLED, DriveState.NOT_READY_TO_SWITCH_ON, DriveState.QUICK_STOP_ACTIVE):
        return CW_SHUTDOWN
    if state is DriveState.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON
    return CW_ENABLE_OPERATION


# EMCY error codes (CiA 301 / CiA 402) with a text an operator can act on.  Lookup is by the
# most specific entry first: exact code, then the code's high byte, then its high nibble.
EMCY_TEXTS: dict[int, str] = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2000: "current",
    0x2100: "current on the device input side",
    0x2200: "current inside the device",
    0x2300: "current on the device output side",
    0x2310: "continuous over-current",
    0x2320: "short circuit or earth leakage",
    0x3000: "voltage",
    0x3100: "mains voltage",
    0x3200: "voltage inside the device",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4000: "temperature",
    0x4200: "device temperature",
    0x4310: "drive over-temperature",
    0x5000: "device hardware",
    0x5500: "data storage",
    0x6000: "device software",
    0x6100: "internal software",
    0x6320: "parameter error",
    0x7000: "additional modules",
    0x7300: "sensor",
    0x7305: "incremental encoder 1 fault",
    0x7500: "communication",
    0x8000: "monitoring",
    0x8100: "communication",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8200: "protocol error",
    0x8210: "PDO not processed due to length error",
    0x8220: "PDO length exceeded",
    0x8400: "velocity speed controller",
    0x8611: "following error",
    0x8612: "reference limit",
    0x9000: "external error",
    0xF000: "additional functions",
    0xFF00: "device specific",
}


def emcy_text(code: int) -> str:
    """What an EMCY error code means, from the most specific entry of :data:`EMCY_TEXTS`."""
    for key in (code, code & 0xFFF0, code & 0xFF00, code & 0xF000):
        if key in EMCY_TEXTS:
            return EMCY_TEXTS[key]
    return "unknown error code"


def describe_emcy(code: int, register: int) -> str:
    """One line for a fault message, e.g. ``EMCY 0x2310 (continuous over-current), error register 0x03``."""
    return f"EMCY 0x{code:04X} ({emcy_text(code)}), error register 0x{register:02X}"
