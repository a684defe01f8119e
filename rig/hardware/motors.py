"""The two tendon motors (Dynamixel XL430, Protocol 2.0) through ``dynamixel_sdk``.

Goals and states in tendon ticks from the rest pose read at start, positive closing the finger
(the winding signs in ``hardware.*_sign``). The SDK is imported in :meth:`DynamixelBus.start`.
The SDK version and the tick convention: docs/hardware.md, "Driver notes".
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rig.config import HardwareConfig, MotorConfig
from rig.hardware import xl430
from rig.hardware.dxl_link import DynamixelLink, import_sdk
from rig.interfaces import DeviceError, MotorCommand, MotorState
from rig.kinematics import ticks_from_mm

log = logging.getLogger(__name__)


def _import_sdk() -> Any:
    return import_sdk()


def ping_xl430(bus: Any, name: str, dxl_id: int) -> None:
    """Ping one XL430 through ``bus._call``; no answer names the ID and baud rate to check."""
    try:
        bus._call(name, "ping", lambda: bus._ph.ping(bus._port, dxl_id)[1:])
    except DeviceError as exc:
        if "no status packet" not in str(exc).lower():
            raise
        raise DeviceError(
            f"{exc}: no XL430 answers at ID {dxl_id} at {bus._hw.motor_baudrate} baud on "
            f"{bus.port_name}; check the motor's ID and hardware.motor_baudrate (a Dynamixel "
            "Wizard scan shows both)"
        ) from exc


class DynamixelBus:
    """:class:`rig.interfaces.MotorBus` for two XL430s in position mode on one serial bus.

    Parameters
    ----------
    motor
        Motor ids, ticks per revolution, pulley radius, safe travel, profile velocity.
    hardware
        Port, baud rate, winding signs and retry count.
    link
        The bus when another driver shares it (the stage's XL430); its own otherwise.

    Notes
    -----
    Every bus transaction holds one lock, so a watchdog thread may call :meth:`stop` while the
    capture loop reads. A status packet that times out or fails its CRC is retried
    ``hardware.motor_retries`` times, then raises :class:`DeviceError` naming the motor, the port
    and the SDK's text. :meth:`stop` never raises: it is what runs after faults.
    """

    def __init__(
        self, motor: MotorConfig, hardware: HardwareConfig, link: DynamixelLink | None = None
    ) -> None:
        self._motor = motor
        self._hw = hardware
        self._ids = {"flexor": motor.flexor_id, "extensor": motor.extensor_id}
        self._signs = {
            "flexor": hardware.flexor_take_up_sign,
            "extensor": hardware.extensor_release_sign,
        }
        lo, hi = ticks_from_mm(motor.safe_travel_mm, motor)
        # Round inwards so a clamped goal never exceeds the configured travel.
        self._travel_ticks = (int(np.ceil(lo)), int(np.floor(hi)))
        self._link = link if link is not None else DynamixelLink(hardware)
        self._lock = self._link.lock
        self._sdk: Any = None
        self._port: Any = None
        self._ph: Any = None
        self._sync_write: Any = None
        self._sync_read: Any = None
        self._rest: dict[str, int] = {}
        self.stats: dict[str, int] = {"retries": 0, "reads": 0, "writes": 0}

    # ----------------------------------------------------------------------------------------
    @property
    def port_name(self) -> str:
        return self._hw.motor_port

    @property
    def rest_ticks(self) -> dict[str, int]:
        """Raw Present Position of each motor at :meth:`start` (the zero of tendon ticks)."""
        return dict(self._rest)

    @property
    def travel_ticks(self) -> tuple[int, int]:
        """``motor.safe_travel_mm`` in tendon ticks, ``(min, max)``."""
        return self._travel_ticks

    @property
    def running(self) -> bool:
        return self._port is not None

    def __enter__(self) -> DynamixelBus:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ----------------------------------------------------------------------------------------
    def start(self) -> None:
        """Open the port, ping both motors, set position mode and profile velocity, torque on.

        The order matters: Operating Mode is in EEPROM and only writable with torque off.
        """
        sdk = self._sdk = _import_sdk()
        with self._lock:
            if self._port is not None:
                return
            self._port, self._ph = self._link.open()
        try:
            for name, dxl_id in self._ids.items():
                ping_xl430(self, name, dxl_id)
            for name in self._ids:
                self._write(name, xl430.ADDR_TORQUE_ENABLE, 1, 0)
                self._write(name, xl430.ADDR_OPERATING_MODE, 1, xl430.POSITION_MODE)
                self._write(name, xl430.ADDR_PROFILE_VELOCITY, 4, self._motor.profile_velocity)
            raw = self._read_raw()
            self._rest = {name: raw[name]["position"] for name in self._ids}
            self._check_travel_fits()
            for name in self._ids:
                self._write(name, xl430.ADDR_TORQUE_ENABLE, 1, 1)
            self._sync_write = sdk.GroupSyncWrite(self._port, self._ph, xl430.ADDR_GOAL_POSITION, 4)
        except BaseException:
            self.stop()
            raise

    def _check_travel_fits(self) -> None:
        lo, hi = self._travel_ticks
        for name, rest in self._rest.items():
            ends = sorted((rest + self._signs[name] * lo, rest + self._signs[name] * hi))
            if ends[0] < xl430.POSITION_RANGE_TICKS[0] or ends[1] > xl430.POSITION_RANGE_TICKS[1]:
                raise DeviceError(
                    f"motor {self._ids[name]} ({name}) on {self.port_name}: rest pose "
                    f"{rest} ticks + safe travel {self._motor.safe_travel_mm} mm reaches "
                    f"{ends} ticks, outside position mode's {xl430.POSITION_RANGE_TICKS}; "
                    "re-seat the "
                    "pulley horn so the rest pose sits mid-range"
                )

    def write_goal(self, flexor_ticks: int, extensor_ticks: int) -> MotorCommand:
        """Send both goals in one sync write, clamped to the safe travel.

        Parameters
        ----------
        flexor_ticks, extensor_ticks
            Tendon ticks relative to the rest pose (positive closes the finger; module notes).

        Returns
        -------
        MotorCommand
            The tendon ticks actually sent, ``clamped=True`` if either was limited.
        """
        lo, hi = self._travel_ticks
        # Callers often pass float ticks from ticks_from_mm; round to the nearest tick.
        wanted = {"flexor": round(float(flexor_ticks)), "extensor": round(float(extensor_ticks))}
        sent = {name: min(max(v, lo), hi) for name, v in wanted.items()}
        with self._lock:
            self._require_running("write_goal")
            gsw = self._sync_write
            gsw.clearParam()
            for name, ticks in sent.items():
                raw = (self._rest[name] + self._signs[name] * ticks) & 0xFFFFFFFF
                gsw.addParam(self._ids[name], list(raw.to_bytes(4, "little")))
            # A sync write has no status packet: only a transmit failure is visible here.
            self._call("both", "sync write goal", lambda: (gsw.txPacket(), 0))
            self.stats["writes"] += 1
        return MotorCommand(
            host_time_ns=time.monotonic_ns(),
            flexor_ticks=sent["flexor"],
            extensor_ticks=sent["extensor"],
            clamped=sent != wanted,
        )

    def read_state(self) -> MotorState:
        """One sync read of Realtime Tick .. Present Position (addresses 120-135) of both motors."""
        with self._lock:
            self._require_running("read_state")
            raw = self._read_raw()
            self.stats["reads"] += 1
        host_ns = time.monotonic_ns()
        rel = {n: (raw[n]["position"] - self._rest[n]) * self._signs[n] for n in self._ids}
        return MotorState(
            device_time_ms=raw["flexor"]["tick_ms"],
            host_time_ns=host_ns,
            flexor_ticks=rel["flexor"],
            extensor_ticks=rel["extensor"],
            # Load is reported as the motor sees it, in 0.1 % of stall torque, sign unchanged.
            flexor_load=raw["flexor"]["load"],
            extensor_load=raw["extensor"]["load"],
        )

    def stop(self) -> None:
        """Torque off both motors and close the port; idempotent, never raises."""
        with self._lock:
            if self._port is None:
                return
            # A fault may have left the SDK's port flagged busy mid-transaction.
            self._port.is_using = False
            for name, dxl_id in self._ids.items():
                try:
                    result, _ = self._ph.write1ByteTxRx(
                        self._port, dxl_id, xl430.ADDR_TORQUE_ENABLE, 0
                    )
                    if result != self._sdk.COMM_SUCCESS:
                        log.warning(
                            "motor %d (%s) on %s: torque off not confirmed: %s",
                            dxl_id,
                            name,
                            self.port_name,
                            self._ph.getTxRxResult(result),
                        )
                except Exception as exc:  # see _call: termios.error is not an OSError
                    log.warning(
                        "motor %d on %s: torque off failed: %s", dxl_id, self.port_name, exc
                    )
                finally:
                    self._port.is_using = False
            self._link.close()
            self._port = None
            self._sync_read = None  # bound to the port just closed

    # ----------------------------------------------------------------------------------------
    def _require_running(self, what: str) -> None:
        if self._port is None:
            raise DeviceError(f"motor bus {self.port_name}: {what} while stopped (torque is off)")

    def _raise_packet_error(self, name: str, what: str, error: int) -> None:
        if not error:
            return
        dxl_id = self._ids[name]
        text = self._ph.getRxPacketError(error)
        if error & 0x80:
            status, result, _ = self._ph.read1ByteTxRx(
                self._port, dxl_id, xl430.ADDR_HARDWARE_ERROR
            )
            if result == self._sdk.COMM_SUCCESS:
                text += f" Hardware Error Status: {xl430.describe_hardware_error(status)}"
        raise DeviceError(f"{self._who(name)} on {self.port_name}: {what}: {text}")

    def _write(self, name: str, address: int, size: int, value: int) -> None:
        fn = {
            1: self._ph.write1ByteTxRx,
            2: self._ph.write2ByteTxRx,
            4: self._ph.write4ByteTxRx,
        }[size]
        dxl_id = self._ids[name]
        self._call(
            name,
            f"write {value} at address {address}",
            lambda: fn(self._port, dxl_id, address, value),
        )

    def _read_raw(self) -> dict[str, dict[str, int]]:
        """Sync read 120..135 of both motors; decode tick, load and position (signed)."""
        sdk = self._sdk
        if self._sync_read is None:
            self._sync_read = sdk.GroupSyncRead(
                self._port, self._ph, xl430.STATE_START, xl430.STATE_LENGTH
            )
            for dxl_id in self._ids.values():
                self._sync_read.addParam(dxl_id)
        data: dict[str, list[int]] = {}

        def transaction() -> tuple[int, int]:
            # GroupSyncRead builds the instruction; each status is read with readRx because
            # SDK 4.1.0's GroupSyncRead.rxPacket drops the error byte (hardware alerts).
            result = self._sync_read.txPacket()
            if result != sdk.COMM_SUCCESS:
                self._port.is_using = False
                return result, 0
            for name, dxl_id in self._ids.items():
                payload, result, error = self._ph.readRx(self._port, dxl_id, xl430.STATE_LENGTH)
                if result != sdk.COMM_SUCCESS:
                    current[0] = name
                    return result, 0
                if error:
                    current[0] = name
                    return result, error
                data[name] = list(payload)
            return sdk.COMM_SUCCESS, 0

        current = ["flexor"]
        try:
            self._call(current, "sync read state", transaction)
        finally:
            self._port.is_using = False
        out: dict[str, dict[str, int]] = {}
        for name, payload in data.items():
            if len(payload) != xl430.STATE_LENGTH:
                raise DeviceError(
                    f"motor {self._ids[name]} ({name}) on {self.port_name}: sync read returned "
                    f"{len(payload)} bytes, expected {xl430.STATE_LENGTH}"
                )
            b = bytes(payload)
            out[name] = {
                "tick_ms": xl430.decode_field(b, xl430.ADDR_REALTIME_TICK, 2),
                "load": xl430.decode_field(b, xl430.ADDR_PRESENT_LOAD, 2, signed=True),
                "position": xl430.decode_field(b, xl430.ADDR_PRESENT_POSITION, 4, signed=True),
            }
        return out

    def _call(self, who: str | list[str], what: str, fn: Callable[[], tuple[int, int]]) -> None:
        """Run one SDK transaction returning ``(comm_result, packet_error)``, with retries.

        ``who`` names the motor for messages; a one-item list lets ``fn`` say which motor of a
        group transaction failed.
        """
        sdk = self._sdk
        holder = who if isinstance(who, list) else [who]
        first = holder[0]
        result, error = sdk.COMM_TX_FAIL, 0
        for attempt in range(self._hw.motor_retries + 1):
            if attempt:
                self.stats["retries"] += 1
            holder[0] = first
            try:
                result, error = fn()
            except Exception as exc:
                # A pulled cable surfaces as SerialException/OSError, or as termios.error from
                # the SDK's tcflush (not an OSError): either way this bus is gone.
                self._port.is_using = False
                raise DeviceError(
                    f"{self._who(holder[0])} on {self.port_name}: {what}: serial error: {exc}"
                ) from exc
            if result == sdk.COMM_SUCCESS:
                if error:
                    self._raise_packet_error(holder[0], what, error)
                return
        raise DeviceError(
            f"{self._who(holder[0])} on {self.port_name}: {what} failed after "
            f"{self._hw.motor_retries + 1} attempt(s): {self._ph.getTxRxResult(result)}"
        )

    def _who(self, name: str) -> str:
        if name in self._ids:
            return f"motor {self._ids[name]} ({name})"
        return f"motors {self._ids['flexor']}+{self._ids['extensor']}"
