"""One Dynamixel bus shared by the drivers on it (the tendon motors and the stage's XL430).

The bus is one serial port: every driver on it uses the same ``PortHandler``, packet handler and
lock. The first :meth:`DynamixelLink.open` opens the port, the last :meth:`~DynamixelLink.close`
closes it, so the drivers start and stop in any order. dynamixel-sdk is imported in ``open``.
See docs/hardware.md, "Power and the motor bus".
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any

from rig.config import HardwareConfig
from rig.interfaces import DeviceError


def import_sdk() -> Any:
    """dynamixel_sdk, or a :class:`DeviceError` saying how to install it."""
    try:
        import dynamixel_sdk
    except ImportError as exc:  # pragma: no cover - the dev env ships it
        raise DeviceError("dynamixel-sdk is not installed: pip install dynamixel-sdk") from exc
    return dynamixel_sdk


def _port_handler(sdk: Any, name: str, latency_ms: float) -> Any:
    """dynamixel-sdk's ``PortHandler`` awaiting each status packet for its transfer time plus
    twice ``latency_ms`` (the SDK's rule, with the adapter's latency in place of its constant)."""

    class PortHandler(sdk.PortHandler):  # type: ignore[misc,name-defined]
        def setPacketTimeout(self, packet_length: int) -> None:
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * latency_ms + 2.0

    return PortHandler(name)


class DynamixelLink:
    """The port of ``hardware.motor_port`` at ``hardware.motor_baudrate``, reference-counted."""

    def __init__(self, hardware: HardwareConfig) -> None:
        self._hw = hardware
        #: Held for every transaction by every driver on the bus.
        self.lock = threading.RLock()
        self._users = 0
        self.sdk: Any = None
        self.port: Any = None
        self.packet: Any = None

    @property
    def port_name(self) -> str:
        return self._hw.motor_port

    def open(self) -> tuple[Any, Any]:
        """Open the port if nobody has (``setBaudRate`` opens it at that rate); count a user."""
        with self.lock:
            if self.port is None:
                sdk = self.sdk = import_sdk()
                port = _port_handler(sdk, self.port_name, float(self._hw.motor_latency_ms))
                try:
                    # setBaudRate opens at that rate (openPort would first open at 1 Mbps).
                    ok = port.setBaudRate(self._hw.motor_baudrate)
                except OSError as exc:
                    raise DeviceError(f"motor bus {self.port_name}: cannot open: {exc}") from exc
                if not ok:
                    raise DeviceError(
                        f"motor bus {self.port_name}: baud rate {self._hw.motor_baudrate} is "
                        "not supported by dynamixel-sdk"
                    )
                self.port, self.packet = port, sdk.PacketHandler(2.0)
            self._users += 1
            return self.port, self.packet

    def close(self) -> None:
        """Drop one user; the last one closes the port. Never raises."""
        with self.lock:
            if self._users == 0:
                return
            self._users -= 1
            if self._users or self.port is None:
                return
            with contextlib.suppress(Exception):  # closing a vanished device
                self.port.closePort()
            self.port = None
