"""Device protocols and the timestamped samples they yield.

The twin (``rig/twin``), the hardware drivers (``rig/hardware``) and playback sources all
implement these small Protocols (the camera, the sensor board, the motor bus, the
:class:`ContactStage`, the clock), so capture and controllers swap between them by ``rig=...``.
Every sample keeps its device's own timestamp and the host's receive time; the align stage fits
one onto the other. See docs/design.md §2, "Device protocols".
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True, slots=True)
class ColorFrame:
    """One colour image as the camera gives it.

    ``data`` is the encoded JPEG (MJPG mode) or raw BGRA bytes, never re-encoded before recording.
    """

    index: int
    #: Device timestamp of the exposure in microseconds (Kinect device clock, resets at start).
    device_time_us: int
    host_time_ns: int
    #: ``"jpeg"`` or ``"bgra"``.
    encoding: str
    data: bytes
    width: int
    height: int


@dataclass(frozen=True, slots=True)
class BoardSample:
    """One line from the sensor board: photodiode and load cells, after its moving average."""

    seq: int
    #: Board clock (Arduino ``micros()``), microseconds; wraps and drifts.
    device_time_us: int
    host_time_ns: int
    #: Photodiode ADC counts (10-bit: 0-1023).
    photodiode_counts: int
    #: Load-cell readings in newtons, fingertip x and z axes.
    force_x_n: float
    force_z_n: float
    #: Tendon tension from the in-line load cell (HT 5 kg through an HX711), newtons;
    #: ``None`` when the board has no tendon cell fitted.
    tendon_force_n: float | None = None


@dataclass(frozen=True, slots=True)
class MotorState:
    """Present position and load of each tendon motor, read in one sync read.

    Positions are tendon ticks from the rest pose (the position read at ``start``), signed so
    that positive closes the finger: flexor taken up, extensor released. Which way each motor
    turns for that is the driver's business (pulley winding), not its callers'.
    """

    #: Motor controller time (Dynamixel Realtime Tick, ms) of the read, when available.
    device_time_ms: int
    host_time_ns: int
    flexor_ticks: int
    extensor_ticks: int
    #: Present load in units of 0.1 % of stall torque (signed).
    flexor_load: int
    extensor_load: int


@dataclass(frozen=True, slots=True)
class MotorCommand:
    """Goal positions sent to the motors (after clamping), in tendon ticks from the rest pose."""

    host_time_ns: int
    flexor_ticks: int
    extensor_ticks: int
    #: True when a requested goal was clamped to the safe travel.
    clamped: bool = False


@dataclass(frozen=True, slots=True)
class StageState:
    """Position of the linear stage that presses a surface into the fingertip."""

    device_time_ms: int
    host_time_ns: int
    position_mm: float
    target_mm: float
    #: Contact surface loaded on the stage (``"soft"``, ``"hard"`` or ``"none"``).
    surface: str = "none"


@dataclass(frozen=True, slots=True)
class CameraCalibration:
    """Pinhole intrinsics of the colour camera (Foxglove ``CameraCalibration`` fields)."""

    width: int
    height: int
    #: Row-major 3x3 intrinsic matrix.
    K: tuple[float, ...]
    #: Plumb-bob distortion (k1, k2, p1, p2, k3).
    D: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))
    distortion_model: str = "plumb_bob"

    @property
    def matrix(self) -> np.ndarray:
        return np.asarray(self.K, dtype=np.float64).reshape(3, 3)


class DeviceError(RuntimeError):
    """A device stopped answering or answered garbage it cannot recover from."""


@runtime_checkable
class Camera(Protocol):
    """A colour camera: ``start``, then ``read`` frames in order, then ``stop``."""

    def start(self) -> None: ...

    def read(self, timeout_s: float = 1.0) -> ColorFrame | None:
        """Next frame, or ``None`` if none arrived within ``timeout_s``."""
        ...

    def calibration(self) -> CameraCalibration: ...

    def stop(self) -> None: ...


@runtime_checkable
class SensorBoard(Protocol):
    """The Arduino board streaming photodiode and load-cell samples."""

    def start(self) -> None: ...

    def read(self) -> list[BoardSample]:
        """All samples received since the last call; never blocks."""
        ...

    @property
    def stats(self) -> dict[str, int]:
        """Counters such as ``received``, ``corrupt``, ``missing``."""
        ...

    def stop(self) -> None: ...


@runtime_checkable
class MotorBus(Protocol):
    """The two tendon motors in position mode."""

    def start(self) -> None:
        """Open the bus, set position mode and profile velocity, enable torque."""
        ...

    def write_goal(self, flexor_ticks: int, extensor_ticks: int) -> MotorCommand:
        """Send goals in tendon ticks from rest (positive closes), clamped to the safe travel."""
        ...

    def read_state(self) -> MotorState: ...

    def stop(self) -> None:
        """Disable torque and close the bus; safe to call twice and after a fault."""
        ...


#: The contact surfaces a :class:`ContactStage` carries: the thesis's soft silicone and hard PLA
#: (ch. VI), and ``none`` (nothing on the stage). Protocols and controllers are checked against
#: these before anything runs (:func:`pipeline.capture.protocols.check_press_surfaces`).
SURFACES = ("soft", "hard", "none")


@runtime_checkable
class ContactStage(Protocol):
    """A linear stage that presses a contact surface into the fingertip."""

    def start(self) -> None: ...

    def move_to(self, position_mm: float) -> None: ...

    def set_surface(self, surface: str) -> None:
        """Declare the contact surface now on the stage (``soft``/``hard``; swapped by hand)."""
        ...

    def read_state(self) -> StageState: ...

    def stop(self) -> None: ...


@runtime_checkable
class Clock(Protocol):
    """Host monotonic time; simulated on the twin so that nothing sleeps."""

    def now_ns(self) -> int: ...

    def sleep_until_ns(self, t_ns: int) -> None: ...


@dataclass
class Rig:
    """The devices of one rig, as capture and controllers use them.

    ``truth`` is set only on the twin: it returns the ground-truth records produced since the
    last call (written to ``/sim/truth``, never an input to training).
    """

    camera: Camera
    board: SensorBoard
    motors: MotorBus
    stage: ContactStage
    clock: Clock
    #: ``"twin"``, ``"hardware"`` or ``"playback"``.
    kind: str
    truth: Callable[[], list[dict[str, Any]]] | None = None

    def start(self) -> None:
        """Start every device (motors last, so nothing moves before the sensors stream)."""
        for device in (self.camera, self.board, self.stage, self.motors):
            device.start()

    def stop(self) -> None:
        """Stop every device, motors first; never raises for a device that is already gone."""
        errors: list[BaseException] = []
        for device in (self.motors, self.stage, self.board, self.camera):
            try:
                device.stop()
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise DeviceError(f"{len(errors)} device(s) failed to stop: {errors[0]}") from errors[0]


# -- live view ---------------------------------------------------------------------------------

#: What a loop hands a :class:`LiveSink`, by stream: the record types of this module
#: (``motor_state``: :class:`MotorState`, ``motor_command``: :class:`MotorCommand`,
#: ``board``: :class:`BoardSample`, ``stage``: :class:`StageState`), ``estimates``
#: (``{target: (value, std, valid, reason)}`` of the live estimators), ``event`` (``{"level",
#: "text", "code", "data"}``, levels as the recording's) and ``truth`` (a twin truth record).
LIVE_STREAMS = ("motor_state", "motor_command", "board", "stage", "estimates", "event", "truth")


@runtime_checkable
class LiveSink(Protocol):
    """Where a running loop shows what it does (the live view, ``pipeline.live``).

    ``log`` must return at once and never raise: the loop's timing comes first, and a sink
    that falls behind drops (and counts) what it cannot show.
    """

    def log(self, stream: str, record: Any, t_ns: int) -> None:
        """Show ``record`` of ``stream`` (one of :data:`LIVE_STREAMS`) at host time ``t_ns``."""
        ...


_live_sink: contextvars.ContextVar[LiveSink | None] = contextvars.ContextVar(
    "fibercal_live_sink", default=None
)


def current_live_sink() -> LiveSink | None:
    """The sink of the innermost :func:`live_sink_scope`, or ``None``."""
    return _live_sink.get()


@contextlib.contextmanager
def live_sink_scope(sink: LiveSink | None) -> Iterator[None]:
    """Loops created inside this block show themselves on ``sink`` (``None``: on nothing).

    A runner uses it to hand its live view to controllers that build their own loop.
    """
    token = _live_sink.set(sink)
    try:
        yield
    finally:
        _live_sink.reset(token)
