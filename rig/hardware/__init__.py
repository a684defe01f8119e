"""Drivers for the real rig: Azure Kinect (pyk4a), sensor board and stage (pyserial), and the
tendon motors (dynamixel-sdk). Every vendor library is imported inside the driver that needs it,
when it starts, so this package imports with numpy alone.
"""

from __future__ import annotations

import time

from rig.config import RigConfig
from rig.interfaces import Rig


class MonotonicClock:
    """:class:`rig.interfaces.Clock` on the host's monotonic clock (real sleeping)."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, t_ns: int) -> None:
        delay_s = (t_ns - time.monotonic_ns()) / 1e9
        if delay_s > 0:
            time.sleep(delay_s)


def make_hardware_rig(cfg: RigConfig) -> Rig:
    """Assemble the real rig from ``configs/rig/hardware.yaml`` (nothing is opened yet).

    Pair it with :class:`rig.hardware.watchdog.StallWatchdog` (``rig.board``, ``rig.motors``,
    ``cfg.hardware.stall_timeout_s``) so a stalled sensor stream stops the motors.
    """
    from rig.hardware.board import SerialBoard
    from rig.hardware.kinect import KinectCamera
    from rig.hardware.motors import DynamixelBus
    from rig.hardware.stage import SerialStage

    if cfg.hardware is None:
        raise ValueError(f"rig={cfg.name}: no 'hardware' section; use rig=hardware")
    hw = cfg.hardware
    return Rig(
        camera=KinectCamera(cfg.camera, hw.kinect_device_id),
        board=SerialBoard(cfg.board, hw),
        motors=DynamixelBus(cfg.motor, hw),
        stage=SerialStage(cfg.stage, hw),
        clock=MonotonicClock(),
        kind="hardware",
    )
