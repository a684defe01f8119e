"""The XL430-W250 control table (Protocol 2.0) as the driver uses it: addresses, sizes, decoding.

Addresses and sizes from the ROBOTIS e-manual for the XL430-W250-T (firmware 4x). See
docs/hardware.md, "Driver notes".
"""

from __future__ import annotations

# XL430-W250 control table (Protocol 2.0), e-manual addresses and sizes.
ADDR_OPERATING_MODE = 11  # 1 byte, EEPROM (writable only with torque off)
ADDR_HARDWARE_ERROR = 70  # 1 byte
ADDR_TORQUE_ENABLE = 64  # 1 byte
ADDR_PROFILE_VELOCITY = 112  # 4 bytes
ADDR_GOAL_POSITION = 116  # 4 bytes
ADDR_REALTIME_TICK = 120  # 2 bytes, ms, wraps at 32768
ADDR_PRESENT_LOAD = 126  # 2 bytes, signed, 0.1 % of stall torque
ADDR_PRESENT_POSITION = 132  # 4 bytes, signed
#: One sync read covers Realtime Tick .. Present Position (120..135), so state and device time
#: come from a single transaction.
STATE_START, STATE_LENGTH = ADDR_REALTIME_TICK, 16
POSITION_MODE = 3
#: Goal Position range in position mode (default Min/Max Position Limit).
POSITION_RANGE_TICKS = (0, 4095)

_HW_ERROR_BITS = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}


def decode_field(block: bytes, address: int, size: int, *, signed: bool = False) -> int:
    """Decode one little-endian field of a sync-read block that starts at ``STATE_START``."""
    offset = address - STATE_START
    return int.from_bytes(block[offset : offset + size], "little", signed=signed)


def describe_hardware_error(status: int) -> str:
    """Name the bits of the XL430 Hardware Error Status byte (address 70).

    >>> describe_hardware_error(0b100100)
    'overheating, overload'
    """
    names = [name for bit, name in _HW_ERROR_BITS.items() if status & (1 << bit)]
    return ", ".join(names) or f"unknown (0x{status:02x})"
