"""Opening a serial port for the line-protocol devices (sensor board, stage), pyserial lazily.

See docs/hardware.md, "Serial ports and udev rules".
"""

from __future__ import annotations

from typing import Any

from rig.interfaces import DeviceError


def open_serial(device: str, port: str, baudrate: int, timeout_s: float) -> Any:
    """Open ``port`` with pyserial, turning every failure into a :class:`DeviceError`.

    Parameters
    ----------
    device
        What is on the port, for the message (``"sensor board"``, ``"stage"``).
    port, baudrate, timeout_s
        Passed to ``serial.Serial``; ``timeout_s`` bounds each read.
    """
    try:
        import serial  # lazy: rig/ imports without pyserial
    except ImportError as exc:  # pragma: no cover - pyserial is a core dependency
        raise DeviceError("pyserial is not installed: pip install pyserial") from exc
    try:
        return serial.Serial(port, baudrate, timeout=timeout_s)
    except (serial.SerialException, OSError) as exc:
        raise DeviceError(f"{device} {port}: cannot open: {exc}") from exc
