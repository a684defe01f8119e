"""Replay a recorded session as a rig (``rig=playback``), so capture-like code can re-process it.

The devices release the recording's samples in recorded order on a simulated clock that moves
only through ``sleep_until_ns`` (and camera waits). Playback cannot move anything: motor goals
and stage moves are ignored with one warning each and echoed unclamped. A capture over a
playback replays the recording's own protocol and stops at its last motor state
(``PlaybackMotors.end_ns``). See docs/design.md §2 (the rigs).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from typing import Any

import numpy as np
import pandas as pd

from pipeline.recording import records as rec
from pipeline.recording.reader import FrameRecord, Recording, read_recording
from rig.interfaces import (
    BoardSample,
    CameraCalibration,
    ColorFrame,
    DeviceError,
    MotorCommand,
    MotorState,
    Rig,
    StageState,
)

log = logging.getLogger(__name__)


class PlaybackClock:
    """Simulated host clock: ``now_ns`` moves only forward, when someone sleeps or waits."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = int(start_ns)

    def now_ns(self) -> int:
        return self._now_ns

    def sleep_until_ns(self, t_ns: int) -> None:
        self._now_ns = max(self._now_ns, int(t_ns))


def _nearest(times_ns: np.ndarray, t_ns: int) -> int:
    """Index of the entry of sorted ``times_ns`` nearest to ``t_ns``."""
    i = int(np.searchsorted(times_ns, t_ns))
    if i == 0:
        return 0
    if i == len(times_ns):
        return i - 1
    return i if times_ns[i] - t_ns < t_ns - times_ns[i - 1] else i - 1


class _Recorded:
    """Shared plumbing: one recording, one clock, one table looked up by time."""

    def __init__(self, recording: Recording, clock: PlaybackClock, topic: str) -> None:
        self.recording, self.clock, self.topic = recording, clock, topic
        table = recording.tables[topic]
        self._table = table.sort_values("host_time_ns", kind="stable") if len(table) else table
        self._times = self._table["host_time_ns"].to_numpy(np.int64) if len(table) else None
        self._warned = False

    def _row_nearest_now(self) -> dict[str, Any]:
        if self._times is None:
            raise DeviceError(
                f"{self.recording.path}: topic {self.topic} has no messages to replay"
            )
        row = self._table.iloc[_nearest(self._times, self.clock.now_ns())]
        return {k: v.item() if hasattr(v, "item") else v for k, v in row.items()}

    def _warn_once(self, what: str) -> None:
        if not self._warned:
            log.warning("%s: playback of %s ignores %s", self.topic, self.recording.path, what)
            self._warned = True

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass


class PlaybackCamera(_Recorded):
    """Frames of ``/camera/color`` in recorded order; ``read`` waits on the simulated clock."""

    def __init__(self, recording: Recording, clock: PlaybackClock) -> None:
        super().__init__(recording, clock, rec.TOPIC_COLOR_META)
        self._frames: Iterator[FrameRecord] | None = None
        self._next: FrameRecord | None = None
        self._sizes = {
            int(i): (int(w), int(h))
            for i, w, h in recording.frames[["index", "width", "height"]].itertuples(False)
        }

    def start(self) -> None:
        self._frames = self.recording.iter_frames()
        self._next = next(self._frames, None)

    def read(self, timeout_s: float = 1.0) -> ColorFrame | None:
        """The next frame if it was recorded within ``timeout_s`` of now; else wait, ``None``."""
        if self._frames is None:
            raise DeviceError(f"{self.recording.path}: playback camera read before start()")
        deadline_ns = self.clock.now_ns() + int(timeout_s * 1e9)
        nxt = self._next
        if nxt is None or nxt.host_time_ns > deadline_ns:
            self.clock.sleep_until_ns(deadline_ns)
            return None
        self.clock.sleep_until_ns(nxt.host_time_ns)
        self._next = next(self._frames, None)
        width, height = self._sizes.get(nxt.index, (0, 0))
        return ColorFrame(
            nxt.index, nxt.device_time_us, nxt.host_time_ns, "jpeg", nxt.jpeg, width, height
        )

    def calibration(self) -> CameraCalibration:
        if self.recording.calibration is None:
            raise DeviceError(
                f"{self.recording.path}: topic {rec.TOPIC_CALIBRATION} has no messages to replay"
            )
        return self.recording.calibration

    def stop(self) -> None:
        if self._frames is not None:
            self._frames.close()  # type: ignore[attr-defined] - a generator: closes the file
        self._frames = self._next = None


class PlaybackBoard(_Recorded):
    """Board samples released once the clock has passed their recorded host time."""

    def __init__(self, recording: Recording, clock: PlaybackClock) -> None:
        super().__init__(recording, clock, rec.TOPIC_BOARD)
        # Recorded order is file order; host times are non-decreasing within a capture.
        self._rows = list(recording.board[list(rec.BOARD_FIELDS)].itertuples(False))
        # Running max: searchsorted needs sorted times, and a clock step back must not reorder.
        self._t = np.maximum.accumulate(recording.board["host_time_ns"].to_numpy(np.int64))
        self._pos = 0

    def read(self) -> list[BoardSample]:
        end = int(np.searchsorted(self._t, self.clock.now_ns(), side="right"))
        end = max(end, self._pos)
        out = [
            BoardSample(
                int(s),
                int(d),
                int(h),
                int(c),
                float(fx),
                float(fz),
                None if ft is None or ft != ft else float(ft),  # NaN: no tendon cell
            )
            for s, d, h, c, fx, fz, ft in self._rows[self._pos : end]
        ]
        self._pos = end
        return out

    @property
    def stats(self) -> dict[str, int]:
        return {"received": self._pos, "corrupt": 0, "missing": 0}


class PlaybackMotors(_Recorded):
    """Recorded motor states; goals are ignored (see the module docstring)."""

    def __init__(self, recording: Recording, clock: PlaybackClock) -> None:
        super().__init__(recording, clock, rec.TOPIC_MOTOR_STATE)
        #: Host time of the last recorded state: a replay has nothing to say after it.
        self.end_ns = int(self._times.max()) if self._times is not None else None

    def write_goal(self, flexor_ticks: int, extensor_ticks: int) -> MotorCommand:
        self._warn_once("motor goals (nothing moves)")
        return MotorCommand(self.clock.now_ns(), int(flexor_ticks), int(extensor_ticks), False)

    def read_state(self) -> MotorState:
        return MotorState(**self._row_nearest_now())


class PlaybackStage(_Recorded):
    """Recorded stage states; moves and surface changes are ignored."""

    def __init__(self, recording: Recording, clock: PlaybackClock) -> None:
        super().__init__(recording, clock, rec.TOPIC_STAGE)

    def move_to(self, position_mm: float) -> None:
        self._warn_once("stage moves (nothing moves)")

    def set_surface(self, surface: str) -> None:
        self._warn_once("surface changes")

    def read_state(self) -> StageState:
        return StageState(**self._row_nearest_now())


def _truth_source(recording: Recording, clock: PlaybackClock) -> Any:
    truth: pd.DataFrame = recording.truth
    if not len(truth) or "t_ns" not in truth.columns:
        return None
    records = truth.to_dict("records")
    t = np.maximum.accumulate(truth["t_ns"].to_numpy(np.int64))
    pos = 0

    def released() -> list[dict[str, Any]]:
        nonlocal pos
        end = max(pos, int(np.searchsorted(t, clock.now_ns(), side="right")))
        out, pos = records[pos:end], end
        return out

    return released


def make_playback_rig(path: str | os.PathLike[str]) -> Rig:
    """A :class:`~rig.interfaces.Rig` of kind ``"playback"`` replaying the recording at ``path``.

    The clock starts at the recording's first log time. ``rig.truth`` replays ``/sim/truth``
    when the recording has it (twin sessions), else it is ``None``.

    Raises
    ------
    RecordingError
        The file is missing, empty or not MCAP.
    """
    recording = read_recording(path)
    start_ns = recording.time_span_ns[0] if recording.time_span_ns else 0
    clock = PlaybackClock(start_ns)
    return Rig(
        camera=PlaybackCamera(recording, clock),
        board=PlaybackBoard(recording, clock),
        motors=PlaybackMotors(recording, clock),
        stage=PlaybackStage(recording, clock),
        clock=clock,
        kind="playback",
        truth=_truth_source(recording, clock),
    )
