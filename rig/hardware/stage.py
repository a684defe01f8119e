"""The linear stage that presses a surface into the fingertip, over pyserial.

Request/response lines as in ``rig/firmware/PROTOCOL.md`` section 2 (``HELLO?``, ``MOVE <mm>``,
``POS?``, ``STOP``). ``pyserial`` is imported in :meth:`SerialStage.start`. The clamp and the
surface check here serve the Dynamixel stage too. See docs/hardware.md.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from rig.config import HardwareConfig, StageConfig
from rig.hardware.serial_port import open_serial
from rig.interfaces import SURFACES, DeviceError, StageState

log = logging.getLogger(__name__)


def clamp_target_mm(position_mm: float, travel_mm: list[float], stage: str) -> tuple[float, bool]:
    """``(position_mm inside stage.travel_mm, whether it was clamped)``; a clamp is logged."""
    lo, hi = (float(v) for v in travel_mm)
    target = min(max(float(position_mm), lo), hi)
    clamped = target != float(position_mm)
    if clamped:
        log.warning("stage %s: target %.3f mm clamped to %.3f", stage, position_mm, target)
    return target, clamped


def check_surface(surface: str) -> str:
    """``surface`` if it is one of :data:`rig.interfaces.SURFACES`, else a :class:`ValueError`."""
    if surface not in SURFACES:
        raise ValueError(f"stage surface must be one of {SURFACES}, got {surface!r}")
    return surface


class SerialStage:
    """:class:`rig.interfaces.ContactStage` speaking the stage line protocol.

    Parameters
    ----------
    stage
        Travel range used to clamp targets.
    hardware
        ``stage_port``, ``stage_baudrate`` and ``stage_reply_timeout_s``.

    Notes
    -----
    Targets outside ``stage.travel_mm`` are clamped before sending (``last_move_clamped``).
    A reply that does not arrive within ``hardware.stage_reply_timeout_s``, or an ``ERR`` line,
    raises :class:`DeviceError` naming the port and the command.
    """

    def __init__(self, stage: StageConfig, hardware: HardwareConfig) -> None:
        self._stage = stage
        self._hw = hardware
        self._serial: Any = None
        self._lock = threading.Lock()
        self._surface = "none"
        self._target_mm = float(stage.travel_mm[0])
        self.last_move_clamped = False
        #: The stage's reply to ``HELLO?``.
        self.hello: str | None = None

    @property
    def port_name(self) -> str:
        return self._hw.stage_port

    def start(self) -> None:
        """Open the port and check that a stage answers ``HELLO?``."""
        if self._serial is not None:
            return
        self._serial = open_serial(
            "stage", self.port_name, self._hw.stage_baudrate, self._hw.stage_reply_timeout_s
        )
        try:
            reply = self._ask("HELLO?")
            if not reply.startswith("HELLO fibercal_stage"):
                raise DeviceError(f"stage {self.port_name}: unexpected hello {reply!r}")
            self.hello = reply
        except BaseException:
            self.stop()
            raise

    def move_to(self, position_mm: float) -> None:
        """Set the target (clamped to ``stage.travel_mm``); the stage moves in the background."""
        target, self.last_move_clamped = clamp_target_mm(
            position_mm, self._stage.travel_mm, self.port_name
        )
        reply = self._ask(f"MOVE {target:.4f}")
        if not reply.startswith("OK MOVE"):
            raise DeviceError(f"stage {self.port_name}: MOVE {target:.4f} got {reply!r}")
        self._target_mm = target

    def set_surface(self, surface: str) -> None:
        """Record the contact surface the operator installed (not sent to the stage)."""
        self._surface = check_surface(surface)

    def read_state(self) -> StageState:
        """``POS?``: present position, target and the stage clock."""
        reply = self._ask("POS?")
        host_ns = time.monotonic_ns()
        words = reply.split()
        try:
            if len(words) != 4 or words[0] != "POS":
                raise ValueError("expected 'POS <position_mm> <target_mm> <ms>'")
            position_mm, target_mm, ms = float(words[1]), float(words[2]), int(words[3])
        except ValueError as exc:
            raise DeviceError(f"stage {self.port_name}: bad POS reply {reply!r}: {exc}") from exc
        return StageState(
            device_time_ms=ms,
            host_time_ns=host_ns,
            position_mm=position_mm,
            target_mm=target_mm,
            surface=self._surface,
        )

    def stop(self) -> None:
        """Ask the stage to hold its position, then close the port; idempotent, never raises."""
        with self._lock:
            ser, self._serial = self._serial, None
        if ser is None:
            return
        try:
            ser.write(b"STOP\n")
            ser.flush()
            ser.readline()  # "OK STOP" or timeout; either way we are done
        except Exception as exc:  # SerialException/OSError after an unplug
            log.warning("stage %s: STOP not confirmed: %s", self.port_name, exc)
        finally:
            try:
                ser.close()
            except OSError as exc:  # pragma: no cover
                log.warning("stage %s: close failed: %s", self.port_name, exc)

    # ----------------------------------------------------------------------------------------
    def _ask(self, command: str) -> str:
        with self._lock:
            if self._serial is None:
                raise DeviceError(f"stage {self.port_name}: {command} while stopped")
            try:
                self._serial.reset_input_buffer()  # drop any late reply to an earlier command
                self._serial.write(command.encode("ascii") + b"\n")
                raw = self._serial.readline()
            except Exception as exc:  # SerialException/OSError when the stage goes away
                raise DeviceError(
                    f"stage {self.port_name}: {command}: serial error: {exc}"
                ) from exc
        if not raw.endswith(b"\n"):
            raise DeviceError(
                f"stage {self.port_name}: no reply to {command!r} within "
                f"{self._hw.stage_reply_timeout_s} s (got {raw!r})"
            )
        reply = raw.decode("ascii", "replace").strip()
        if reply.startswith("ERR"):
            raise DeviceError(f"stage {self.port_name}: {command!r} refused: {reply}")
        return reply
