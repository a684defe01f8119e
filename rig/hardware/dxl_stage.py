"""The linear stage as the thesis built it (ch. VI 3): a third XL430 on the tendon motors'
Dynamixel bus, in position mode, turning a lead screw.

Stage 0 is the position read at :meth:`DynamixelStage.start`; the stage's clock is the XL430's
Realtime Tick. The conversion to millimetres: docs/hardware.md, "Driver notes".
"""

from __future__ import annotations

import logging
import time
from typing import Any

from rig.config import HardwareConfig, MotorConfig, StageConfig
from rig.hardware import xl430
from rig.hardware.dxl_link import DynamixelLink
from rig.hardware.motors import ping_xl430
from rig.hardware.stage import check_surface, clamp_target_mm
from rig.interfaces import DeviceError, StageState

log = logging.getLogger(__name__)

#: XL430 e-manual: Profile Velocity unit, rev/min.
PROFILE_VELOCITY_UNIT_RPM = 0.229


class DynamixelStage:
    """:class:`rig.interfaces.ContactStage` on the XL430 ``stage.motor_id`` of the motor bus.

    Parameters
    ----------
    stage
        Travel, speed limit, motor ID and lead-screw pitch.
    motor
        Ticks per revolution (the same XL430 encoder as the tendon motors).
    hardware
        The bus (``motor_port``, ``motor_baudrate``), retries, ``stage_advance_sign``.
    link
        The bus shared with :class:`rig.hardware.motors.DynamixelBus`.
    """

    def __init__(
        self,
        stage: StageConfig,
        motor: MotorConfig,
        hardware: HardwareConfig,
        link: DynamixelLink | None = None,
    ) -> None:
        if stage.motor_id is None or stage.lead_screw_pitch_mm is None:
            raise ValueError("rig.stage: motor_id and lead_screw_pitch_mm are needed for the XL430")
        self._stage = stage
        self._hw = hardware
        self._link = link if link is not None else DynamixelLink(hardware)
        self._lock = self._link.lock
        self._id = int(stage.motor_id)
        self._ticks_per_mm = motor.ticks_per_rev / float(stage.lead_screw_pitch_mm)
        self._sign = hardware.stage_advance_sign
        self._sdk: Any = None
        self._port: Any = None
        self._ph: Any = None
        self._home: int | None = None
        self._surface = "none"
        self._target_mm = float(stage.travel_mm[0])
        self.last_move_clamped = False

    @property
    def port_name(self) -> str:
        return self._hw.motor_port

    @property
    def profile_velocity(self) -> int:
        """``stage.max_speed_mm_s`` as XL430 Profile Velocity units (0.229 rev/min)."""
        rpm = self._stage.max_speed_mm_s / float(self._stage.lead_screw_pitch_mm) * 60.0
        return max(1, round(rpm / PROFILE_VELOCITY_UNIT_RPM))

    def start(self) -> None:
        """Ping the stage XL430, position mode, profile velocity, record home, torque on."""
        with self._lock:
            if self._port is not None:
                return
            self._port, self._ph = self._link.open()
            self._sdk = self._link.sdk
        try:
            ping_xl430(self, "stage", self._id)
            self._write(xl430.ADDR_TORQUE_ENABLE, 1, 0)
            self._write(xl430.ADDR_OPERATING_MODE, 1, xl430.POSITION_MODE)
            self._write(xl430.ADDR_PROFILE_VELOCITY, 4, self.profile_velocity)
            self._home = self._read_state_raw()[1]
            self._write(xl430.ADDR_TORQUE_ENABLE, 1, 1)
        except BaseException:
            self.stop()
            raise

    def move_to(self, position_mm: float) -> None:
        """Set the target (clamped to ``stage.travel_mm``); the XL430 moves at the profile."""
        target, self.last_move_clamped = clamp_target_mm(
            position_mm, self._stage.travel_mm, f"XL430 {self._id}"
        )
        self._require_running("move_to")
        assert self._home is not None
        goal = self._home + self._sign * round(target * self._ticks_per_mm)
        self._write(xl430.ADDR_GOAL_POSITION, 4, goal & 0xFFFFFFFF)
        self._target_mm = target

    def set_surface(self, surface: str) -> None:
        """Record the contact surface the operator installed (not sent to the motor)."""
        self._surface = check_surface(surface)

    def read_state(self) -> StageState:
        """Realtime Tick and Present Position in one read (addresses 120-135)."""
        self._require_running("read_state")
        tick_ms, ticks = self._read_state_raw()
        assert self._home is not None
        return StageState(
            device_time_ms=tick_ms,
            host_time_ns=time.monotonic_ns(),
            position_mm=(ticks - self._home) * self._sign / self._ticks_per_mm,
            target_mm=self._target_mm,
            surface=self._surface,
        )

    def stop(self) -> None:
        """Torque off and release the bus; idempotent, never raises."""
        with self._lock:
            if self._port is None:
                return
            self._port.is_using = False
            try:
                result, _ = self._ph.write1ByteTxRx(
                    self._port, self._id, xl430.ADDR_TORQUE_ENABLE, 0
                )
                if result != self._sdk.COMM_SUCCESS:
                    log.warning("stage XL430 %d: torque off not confirmed", self._id)
            except Exception as exc:  # termios.error after an unplug is not an OSError
                log.warning(
                    "stage XL430 %d on %s: torque off failed: %s", self._id, self.port_name, exc
                )
            finally:
                self._port.is_using = False
            self._link.close()
            self._port = None

    # ----------------------------------------------------------------------------------------
    def _require_running(self, what: str) -> None:
        if self._port is None:
            raise DeviceError(f"stage XL430 {self._id} on {self.port_name}: {what} while stopped")

    def _call(self, name: str, what: str, fn: Any) -> None:
        """One transaction ``fn() -> (comm_result, packet_error)`` with ``motor_retries``."""
        sdk = self._sdk
        result, error = sdk.COMM_TX_FAIL, 0
        with self._lock:
            for _ in range(self._hw.motor_retries + 1):
                try:
                    result, error = fn()
                except Exception as exc:
                    self._port.is_using = False
                    raise DeviceError(
                        f"stage XL430 {self._id} on {self.port_name}: {what}: serial error: {exc}"
                    ) from exc
                if result == sdk.COMM_SUCCESS:
                    if error:
                        raise DeviceError(
                            f"stage XL430 {self._id} on {self.port_name}: {what}: "
                            f"{self._ph.getRxPacketError(error)}"
                        )
                    return
        raise DeviceError(
            f"stage XL430 {self._id} on {self.port_name}: {what} failed after "
            f"{self._hw.motor_retries + 1} attempt(s): {self._ph.getTxRxResult(result)}"
        )

    def _write(self, address: int, size: int, value: int) -> None:
        fn = {1: self._ph.write1ByteTxRx, 4: self._ph.write4ByteTxRx}[size]
        self._call(
            "stage", f"write {value} at address {address}",
            lambda: fn(self._port, self._id, address, value),
        )  # fmt: skip

    def _read_state_raw(self) -> tuple[int, int]:
        out: list[Any] = []

        def transaction() -> tuple[int, int]:
            data, result, error = self._ph.readTxRx(
                self._port, self._id, xl430.STATE_START, xl430.STATE_LENGTH
            )
            out[:] = [data]
            return result, error

        self._call("stage", "read state", transaction)
        block = bytes(out[0])
        if len(block) != xl430.STATE_LENGTH:
            raise DeviceError(
                f"stage XL430 {self._id} on {self.port_name}: read {len(block)} bytes, "
                f"expected {xl430.STATE_LENGTH}"
            )
        tick = xl430.decode_field(block, xl430.ADDR_REALTIME_TICK, 2)
        pos = xl430.decode_field(block, xl430.ADDR_PRESENT_POSITION, 4, signed=True)
        return tick, pos
