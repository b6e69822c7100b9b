"""The CiA 402 drive state machine, as a table (docs/design.md §1.3).

Pure functions: :func:`decode_command` maps a controlword (and the previous one, for
the fault-reset edge) to a :class:`Command`; :func:`next_state` looks the transition up
in :data:`TRANSITIONS`; :func:`statusword` builds the statusword of a state with its
flag bits. Enums throughout, never strings.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class State(IntEnum):
    """The eight states of the CiA 402 power state machine."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class Command(IntEnum):
    """Device control commands encoded in the controlword."""

    NONE = 0
    SHUTDOWN = 1
    SWITCH_ON = 2
    ENABLE_OPERATION = 3
    DISABLE_VOLTAGE = 4
    QUICK_STOP = 5
    FAULT_RESET = 6


class Mode(IntEnum):
    """Modes of operation (0x6060/0x6061) this project knows."""

    NONE = 0
    CSP = 8
    CSV = 9
    CST = 10


class Status(IntFlag):
    """Statusword flag bits beyond the state-coding bits."""

    VOLTAGE_ENABLED = 1 << 4
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT = 1 << 11
    TORQUE_APPLIED = 1 << 12  # the cyclic target (torque, position, velocity) is followed
    FOLLOWING_ERROR = 1 << 13


class Cw(IntFlag):
    """Controlword bits."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  # active low
    ENABLE_OPERATION = 1 << 3
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


# Conventional controlword values a master sends.
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE_OPERATION = 0x0F
CW_DISABLE_OPERATION = 0x07
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_FAULT_RESET = 0x80

# (mask, value) that identifies each state in the statusword (docs/design.md §1.3)
STATE_CODES: dict[State, tuple[int, int]] = {
    State.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    State.SWITCH_ON_DISABLED: (0x4F, 0x40),
    State.READY_TO_SWITCH_ON: (0x6F, 0x21),
    State.SWITCHED_ON: (0x6F, 0x23),
    State.OPERATION_ENABLED: (0x6F, 0x27),
    State.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    State.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    State.FAULT: (0x4F, 0x08),
}

# States in which the power stage has voltage applied (statusword bit 4).
_VOLTAGE_STATES = frozenset(
    {
        State.READY_TO_SWITCH_ON,
        State.SWITCHED_ON,
        State.OPERATION_ENABLED,
        State.QUICK_STOP_ACTIVE,
        State.FAULT_REACTION_ACTIVE,
    }
)

# statusword of each state before flag bits (the state code, plus bit 4 where powered)
_STATUS_BASE: dict[State, int] = {
    st: value | (int(Status.VOLTAGE_ENABLED) if st in _VOLTAGE_STATES else 0)
    for st, (_, value) in STATE_CODES.items()
}

# States in which the drive produces torque.
TORQUE_STATES = frozenset(
    {State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE}
)

# (state, command) -> (next state, CiA 402 transition number). Commands absent for a
# state are illegal there and leave the state unchanged.
TRANSITIONS: dict[tuple[State, Command], tuple[State, int]] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 2),
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): (State.SWITCHED_ON, 3),
    # 0x0F from Ready to Switch On switches on first (3); enable follows on the next word.
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): (State.SWITCHED_ON, 3),
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 4),
    (State.OPERATION_ENABLED, Command.SWITCH_ON): (State.SWITCHED_ON, 5),
    (State.SWITCHED_ON, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 6),
    (State.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 7),
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 7),
    (State.OPERATION_ENABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 8),
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 9),
    (State.SWITCHED_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 10),
    (State.SWITCHED_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 10),
    (State.OPERATION_ENABLED, Command.QUICK_STOP): (State.QUICK_STOP_ACTIVE, 11),
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 12),
    (State.FAULT, Command.FAULT_RESET): (State.SWITCH_ON_DISABLED, 15),
    (State.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 16),
}

# Commands that keep a state as it is: repeated every cycle by a master, never illegal.
HOLD_COMMANDS: dict[State, frozenset[Command]] = {
    State.SWITCH_ON_DISABLED: frozenset({Command.DISABLE_VOLTAGE, Command.QUICK_STOP}),
    State.READY_TO_SWITCH_ON: frozenset({Command.SHUTDOWN}),
    State.SWITCHED_ON: frozenset({Command.SWITCH_ON}),
    State.OPERATION_ENABLED: frozenset({Command.ENABLE_OPERATION}),
    State.QUICK_STOP_ACTIVE: frozenset({Command.QUICK_STOP}),
    State.FAULT: frozenset(set(Command) - {Command.FAULT_RESET}),
    State.FAULT_REACTION_ACTIVE: frozenset(set(Command)),
    State.NOT_READY_TO_SWITCH_ON: frozenset(set(Command)),
}


def is_illegal(state: State, command: Command) -> bool:
    """A command with no transition from ``state`` that does not merely hold it."""
    return (
        command is not Command.NONE
        and (state, command) not in TRANSITIONS
        and command not in HOLD_COMMANDS[state]
    )


# Automatic transitions (no command): 0 power-on, 1 self-test done, 13 fault, 14 reaction done.
AUTO_TRANSITIONS: dict[int, tuple[State | None, State]] = {
    0: (None, State.NOT_READY_TO_SWITCH_ON),
    1: (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED),
    13: (None, State.FAULT_REACTION_ACTIVE),  # from any state but the two fault states
    14: (State.FAULT_REACTION_ACTIVE, State.FAULT),
}


def decode_command(controlword: int, previous: int = 0) -> Command:
    """The command a controlword carries; the fault reset needs the rising edge of bit 7."""
    cw = controlword & 0xFFFF
    if cw & Cw.FAULT_RESET:
        return Command.FAULT_RESET if not previous & Cw.FAULT_RESET else Command.NONE
    if not cw & Cw.ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not cw & Cw.QUICK_STOP:
        return Command.QUICK_STOP
    low = cw & 0x0F
    if low == 0x06 or low == 0x0E:
        return Command.SHUTDOWN
    if low == 0x07:
        return Command.SWITCH_ON
    if low == 0x0F:
        return Command.ENABLE_OPERATION
    return Command.NONE


def next_state(state: State, command: Command) -> tuple[State, int | None]:
    """The state after ``command`` in ``state`` and the transition number (None: no change)."""
    hit = TRANSITIONS.get((state, command))
    if hit is None:
        return state, None
    return hit


def fault_transition(state: State) -> tuple[State, int | None]:
    """Transition 13 on a fault; already faulted states stay where they are."""
    if state in (State.FAULT_REACTION_ACTIVE, State.FAULT):
        return state, None
    return State.FAULT_REACTION_ACTIVE, 13


def statusword(state: State, flags: int = 0) -> int:
    """The statusword of ``state`` with extra ``flags`` (:class:`Status` bits)."""
    return (_STATUS_BASE[state] | int(flags)) & 0xFFFF


# decoding tables: the 0x6F-coded states first, so they are not taken for 0x4F ones
_DECODE = {v: st for st, (m, v) in STATE_CODES.items() if m == 0x6F}
_DECODE_4F = {v: st for st, (m, v) in STATE_CODES.items() if m == 0x4F}


def state_from_statusword(word: int) -> State:
    """Decode the state from a statusword (master side); raises on an invalid code."""
    st = _DECODE.get(word & 0x6F)
    if st is None:
        st = _DECODE_4F.get(word & 0x4F)
    if st is not None:
        return st
    raise ValueError(f"statusword 0x{word:04X} encodes no CiA 402 state")


# -- option codes (docs/design.md §1.3) ---------------------------------------------------


class Ramp(IntEnum):
    """How a drive stops when an option code asks it to (CiA 402 option-code values)."""

    NONE = 0  # disable the drive function at once: torque off (brake per its delay)
    SLOW_DOWN = 1  # velocity ramp at the profile deceleration 0x6084
    QUICK_STOP = 2  # velocity ramp at the quick-stop deceleration 0x6085
    CURRENT_LIMIT = 3  # velocity demand 0 at once, braking at the torque limit 0x6072
    VOLTAGE_LIMIT = 4  # as CURRENT_LIMIT (the emulated drive has no bus-voltage model)


# 0x605A quick stop option code -> (ramp, the drive stays in Quick Stop Active after it)
QUICK_STOP_OPTIONS: dict[int, tuple[Ramp, bool]] = {
    0: (Ramp.NONE, False),
    1: (Ramp.SLOW_DOWN, False),
    2: (Ramp.QUICK_STOP, False),
    3: (Ramp.CURRENT_LIMIT, False),
    4: (Ramp.VOLTAGE_LIMIT, False),
    5: (Ramp.SLOW_DOWN, True),
    6: (Ramp.QUICK_STOP, True),
    7: (Ramp.CURRENT_LIMIT, True),
    8: (Ramp.VOLTAGE_LIMIT, True),
}
# 0x605B shutdown (transition 8) and 0x605C disable operation (transition 5) option codes
SHUTDOWN_OPTIONS: dict[int, Ramp] = {0: Ramp.NONE, 1: Ramp.SLOW_DOWN}
DISABLE_OPERATION_OPTIONS: dict[int, Ramp] = {0: Ramp.NONE, 1: Ramp.SLOW_DOWN}
# 0x605D halt option code (controlword bit 8): the axis stops and stays in Operation Enabled
HALT_OPTIONS: dict[int, Ramp] = {
    1: Ramp.SLOW_DOWN,
    2: Ramp.QUICK_STOP,
    3: Ramp.CURRENT_LIMIT,
    4: Ramp.VOLTAGE_LIMIT,
}
# 0x605E fault reaction option code (Fault Reaction Active, then Fault)
FAULT_REACTION_OPTIONS: dict[int, Ramp] = {
    0: Ramp.NONE,
    1: Ramp.SLOW_DOWN,
    2: Ramp.QUICK_STOP,
    3: Ramp.CURRENT_LIMIT,
    4: Ramp.VOLTAGE_LIMIT,
}

# 0x6502 supported drive modes: bit n-1 for mode n (CSP 8 -> bit 7, CSV 9 -> 8, CST 10 -> 9)
SUPPORTED_MODES = frozenset({Mode.CSP, Mode.CSV, Mode.CST})


def supported_modes_word(modes: frozenset[Mode] = SUPPORTED_MODES) -> int:
    """The 0x6502 bit field of ``modes`` (CiA 402: bit 7 CSP, 8 CSV, 9 CST)."""
    word = 0
    for m in modes:
        word |= 1 << (int(m) - 1)
    return word
