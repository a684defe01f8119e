"""Drivers for the real rig: Azure Kinect (pyk4a) or a UVC webcam (OpenCV), sensor board and
stage (pyserial), and the tendon motors (dynamixel-sdk). Every vendor library is imported inside
the driver that needs it, when it starts, so this package imports with numpy alone. See
docs/hardware.md.
"""

from __future__ import annotations

import time
from typing import Any

from rig.config import RigConfig
from rig.interfaces import Clock, Rig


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

    The stage is the third XL430 on the motor bus (``hardware.stage_driver: dynamixel``, one
    shared port) or a serial controller. Devices named in ``hardware.twin_devices`` come from
    the twin (``configs/rig/twin.yaml``'s parameters), run on the host's monotonic clock: the
    sensor board in the AVR emulator, say, with everything else simulated.
    """
    from rig.hardware.board import SerialBoard
    from rig.hardware.dxl_link import DynamixelLink
    from rig.hardware.dxl_stage import DynamixelStage
    from rig.hardware.motors import DynamixelBus
    from rig.hardware.stage import SerialStage

    if cfg.hardware is None:
        raise ValueError(f"rig={cfg.name}: no 'hardware' section; use rig=hardware")
    hw = cfg.hardware
    clock = MonotonicClock()
    twin = set(hw.twin_devices)
    world = _twin_world(cfg, clock) if twin else None
    link = DynamixelLink(hw)
    camera: Any
    motors: Any
    stage: Any
    if world is not None and "camera" in twin:
        from rig.twin.camera import TwinCamera

        camera = TwinCamera(world)
    else:
        camera = make_camera(cfg, clock)
    if world is not None and "motors" in twin:
        from rig.twin.motors import TwinMotorBus

        motors = TwinMotorBus(world)
    else:
        motors = DynamixelBus(cfg.motor, hw, link)
    if world is not None and "stage" in twin:
        from rig.twin.contact import TwinStage

        stage = TwinStage(world)
    elif hw.stage_driver == "dynamixel":
        stage = DynamixelStage(cfg.stage, cfg.motor, hw, link)
    else:
        stage = SerialStage(cfg.stage, hw)
    return Rig(
        camera=camera,
        board=SerialBoard(cfg.board, hw),
        motors=motors,
        stage=stage,
        clock=clock,
        kind="hardware",
    )


def make_camera(cfg: RigConfig, clock: Clock | None = None) -> Any:
    """The colour camera ``hardware.camera`` names (nothing is opened yet); a recording
    (``mkv``) plays in real time on ``clock`` (default: the host's monotonic clock)."""
    hw = cfg.hardware
    if hw is None:
        raise ValueError(f"rig={cfg.name}: no 'hardware' section; use rig=hardware")
    if hw.camera == "mkv":
        from rig.hardware.kinect import KinectPlayback

        return KinectPlayback(str(hw.mkv_path), clock=clock or MonotonicClock())
    if hw.camera == "orbbec":
        from rig.hardware.orbbec import OrbbecCamera

        return OrbbecCamera(cfg.camera, hw.kinect_device_id)
    if hw.camera == "uvc":
        from rig.config import UvcConfig
        from rig.hardware.uvc import UvcCamera

        return UvcCamera(cfg.camera, hw.uvc or UvcConfig())
    from rig.hardware.kinect import KinectCamera

    return KinectCamera(cfg.camera, hw.kinect_device_id)


def _twin_world(cfg: RigConfig, clock: MonotonicClock) -> Any:
    """The twin's world for the devices it stands in for, on the host's clock."""
    import dataclasses

    from rig.config import load_rig_config
    from rig.twin.world import World

    twin = cfg.twin if cfg.twin is not None else load_rig_config("twin").twin
    return World(dataclasses.replace(cfg, twin=twin), clock)  # type: ignore[arg-type]
