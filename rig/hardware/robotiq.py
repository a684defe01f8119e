"""The Robotiq 2F-85 gripper over Modbus RTU (pymodbus), commanded by jaw distance (ch. II 4.2).

:class:`Robotiq2F85` implements :class:`rig.gripper.Gripper`: a distance beyond the stroke is
refused before anything is sent, a silent gripper raises :class:`rig.gripper.GripperTimeout`, a
Modbus exception or a fault :class:`rig.gripper.GripperError`, each naming the port. pymodbus is
imported in :meth:`Robotiq2F85.open`. The register map: docs/hardware.md, "Driver notes".
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

from rig.config import GripperConfig, HardwareConfig
from rig.gripper import GripperError, GripperTimeout, check_stroke

log = logging.getLogger(__name__)

OUTPUT_REGISTER = 0x03E8
INPUT_REGISTER = 0x07D0
ACT, GTO = 0x01, 0x08
STA_ACTIVATED = 3
#: gFLT codes (Robotiq 2F-85 manual, fault status).
FAULTS = {
    0x05: "action delayed: activation must complete first",
    0x07: "the activation bit must be set before an action",
    0x08: "maximum operating temperature exceeded",
    0x09: "no communication for at least 1 s",
    0x0A: "under minimum operating voltage",
    0x0B: "automatic release in progress",
    0x0C: "internal fault",
    0x0D: "activation fault: check for obstructions",
    0x0E: "overcurrent triggered",
    0x0F: "automatic release completed",
}


@dataclass(frozen=True)
class GripperStatus:
    """The robot input registers, decoded."""

    activated: bool
    going: bool
    activation: int
    object_status: int
    fault: int
    position_request: int
    position: int
    current: int


def decode_status(registers: list[int]) -> GripperStatus:
    """Three input registers -> :class:`GripperStatus`.

    Examples
    --------
    >>> s = decode_status([0x3900, 0x00FF, 0xBD00])
    >>> s.activated, s.activation, s.object_status, s.position_request, s.position
    (True, 3, 0, 255, 189)
    """
    if len(registers) != 3:
        raise GripperError(f"2F-85 status: 3 input registers expected, got {len(registers)}")
    # Two bytes a register, high byte first: byte 0 status, 1 reserved, 2 fault, 3 echo,
    # 4 position, 5 current.
    b = [byte for r in registers for byte in ((r >> 8) & 0xFF, r & 0xFF)]
    status, fault, echo, pos, cur = b[0], b[2], b[3], b[4], b[5]
    return GripperStatus(
        activated=bool(status & ACT),
        going=bool(status & GTO),
        activation=(status >> 4) & 0x03,
        object_status=(status >> 6) & 0x03,
        fault=fault & 0x0F,
        position_request=echo,
        position=pos,
        current=cur,
    )


def encode_command(action: int, position: int, speed: int, force: int) -> list[int]:
    """ACTION REQUEST, POSITION, SPEED, FORCE -> the three output registers.

    Examples
    --------
    >>> [hex(r) for r in encode_command(ACT | GTO, 0xFF, 0xFF, 0xFF)]  # the manual's example
    ['0x900', '0xff', '0xffff']
    """
    for name, v in (("position", position), ("speed", speed), ("force", force)):
        if not 0 <= v <= 255:
            raise ValueError(f"2F-85 {name} count must be 0-255, got {v}")
    return [(action & 0xFF) << 8, position & 0xFF, ((speed & 0xFF) << 8) | (force & 0xFF)]


class Robotiq2F85:
    """A :class:`~rig.gripper.Gripper`: a Robotiq 2F-85 on a Modbus RTU port.

    Parameters
    ----------
    gripper
        ``rig.gripper``: stroke, count mapping, speed and force settings.
    hardware
        ``rig.hardware``: ``gripper_port``, ``gripper_baudrate``, ``gripper_device_id``,
        ``gripper_timeout_s``, ``gripper_activate_timeout_s``.
    """

    def __init__(self, gripper: GripperConfig, hardware: HardwareConfig) -> None:
        self.cfg = gripper
        self.hw = hardware
        self.port = hardware.gripper_port
        self._client: Any = None
        lo, hi = gripper.speed_range_mm_s
        share = (min(max(gripper.speed_mm_s, lo), hi) - lo) / (hi - lo)
        self.speed_count = round(255 * share)
        self.last_command_mm: float | None = None

    # -- connection -----------------------------------------------------------------------

    def open(self) -> Robotiq2F85:
        """Open the port (pymodbus imported here); nothing is moved."""
        from pymodbus.client import ModbusSerialClient

        client = ModbusSerialClient(
            port=self.port,
            baudrate=self.hw.gripper_baudrate,
            bytesize=8,
            parity="N",
            stopbits=1,
            timeout=self.hw.gripper_timeout_s,
            retries=0,
        )
        if not client.connect():
            raise GripperError(f"{self.cfg.model} on {self.port}: cannot open the port")
        self._client = client
        return self

    def close(self) -> None:
        """Close the port (the gripper keeps its last position)."""
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self) -> Robotiq2F85:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- registers --------------------------------------------------------------------------

    def _call(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        from pymodbus.exceptions import ModbusException

        if self._client is None:
            raise GripperError(f"{self.cfg.model} on {self.port}: not open")
        try:
            reply = fn(*args, device_id=self.hw.gripper_device_id, **kwargs)
        except ModbusException as exc:
            raise GripperTimeout(
                f"{self.cfg.model} on {self.port}: no answer to {what} within "
                f"{self.hw.gripper_timeout_s} s (Modbus device {self.hw.gripper_device_id})"
            ) from exc
        if reply.isError():
            raise GripperError(f"{self.cfg.model} on {self.port}: {what} refused ({reply})")
        return reply

    def status(self) -> GripperStatus:
        """Read the robot input registers; a gripper fault raises :class:`GripperError`."""
        reply = self._call(
            "status read", self._client.read_input_registers, INPUT_REGISTER, count=3
        )
        st = decode_status(list(reply.registers))
        if st.fault and st.fault in FAULTS and st.fault >= 0x07:
            raise GripperError(
                f"{self.cfg.model} on {self.port}: fault 0x{st.fault:02X}, {FAULTS[st.fault]}"
            )
        return st

    def _write(self, what: str, registers: list[int]) -> None:
        self._call(what, self._client.write_registers, OUTPUT_REGISTER, registers)

    # -- commands ---------------------------------------------------------------------------

    def activate(self) -> None:
        """Reset, then activate and wait for activation to complete (``gSTA`` = 3)."""
        self._write("reset", encode_command(0, 0, 0, 0))
        self._write("activation", encode_command(ACT, 0, 0, 0))
        deadline = time.monotonic() + self.hw.gripper_activate_timeout_s
        while True:
            st = self.status()
            if st.activation == STA_ACTIVATED:
                return
            if time.monotonic() > deadline:
                raise GripperError(
                    f"{self.cfg.model} on {self.port}: activation did not complete within "
                    f"{self.hw.gripper_activate_timeout_s} s (gSTA {st.activation})"
                )
            time.sleep(0.01)

    def distance_to_counts(self, distance_mm: float) -> int:
        """Jaw distance -> position request count (linear over the stroke)."""
        lo, hi = self.cfg.stroke_mm
        c_open, c_closed = self.cfg.position_counts_open_closed
        share = (hi - distance_mm) / (hi - lo)
        return round(c_open + share * (c_closed - c_open))

    def counts_to_distance(self, counts: int) -> float:
        """Position count -> jaw distance, mm."""
        lo, hi = self.cfg.stroke_mm
        c_open, c_closed = self.cfg.position_counts_open_closed
        return hi - (counts - c_open) / (c_closed - c_open) * (hi - lo)

    def move(self, distance_mm: float) -> None:
        """Send the jaws to ``distance_mm`` (beyond the stroke: refused, nothing sent)."""
        check_stroke(distance_mm, self.cfg.stroke_mm, self.cfg.model)
        counts = self.distance_to_counts(distance_mm)
        self._write(
            f"move to {distance_mm:.2f} mm",
            encode_command(ACT | GTO, counts, self.speed_count, self.cfg.force_count),
        )
        self.last_command_mm = distance_mm

    def position_mm(self) -> float:
        """The jaws' measured distance (``gPO``), mm."""
        return self.counts_to_distance(self.status().position)
