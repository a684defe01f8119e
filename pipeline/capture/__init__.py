"""Capture stage: run a motion protocol on a rig and record the session to MCAP.

``python -m pipeline.capture rig=twin protocol=sweep session=<name>`` writes
``data/raw/<session>.mcap``. On the twin the loop runs on simulated time as fast as it can; on
hardware it paces itself on the monotonic clock and reports its cadence. The recording is written
as it goes (chunks closed about every half second), so a capture that dies leaves a file readable
up to the fault; SIGINT/SIGTERM and device errors finish the file cleanly. ``capture.realtime``
paces the twin on the wall clock too, and ``live.enabled`` shows the session in Foxglove while it
records (:mod:`pipeline.live`: every message as written, off the loop's thread).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from pipeline.capture.protocols import Segment, Timeline, build_timeline, check_press_surfaces
from pipeline.config import Config, ProtocolConfig, validate_config
from pipeline.files import exclusive_lock
from pipeline.live import live_view
from pipeline.progress import progress_bar
from pipeline.recording import RecordingWriter, finish_on_signals
from pipeline.recording.reader import CAPTURE_END
from pipeline.stage import CaptureSummary
from rig.config import ConfigError, RigConfig, from_dict, validate
from rig.hardware.watchdog import StallWatchdog
from rig.interfaces import DeviceError, Rig
from rig.kinematics import tendon_commands_from_total, ticks_from_mm
from rig.pacing import RealtimeClock

log = logging.getLogger(__name__)


def make_rig(rig_cfg: RigConfig) -> Rig:
    """The devices for ``rig.kind``: the twin, the hardware drivers or a recording's playback."""
    if rig_cfg.kind == "twin":
        from rig.twin import make_twin_rig

        return make_twin_rig(rig_cfg)
    if rig_cfg.kind == "hardware":
        from rig.hardware import make_hardware_rig

        return make_hardware_rig(rig_cfg)
    from pipeline.recording.playback import make_playback_rig

    if not rig_cfg.playback_path:
        raise ValueError("rig.playback_path: set it to the recording to play back")
    return make_playback_rig(Path(rig_cfg.playback_path))


def session_path(cfg: Config) -> Path:
    """``data/raw/<session>.mcap``; the default name says rig, protocol and seed."""
    name = cfg.session or f"{cfg.rig.name}-{cfg.protocol.name}-s{cfg.rig.seed}"
    if any(c in name for c in "/\\") or name.startswith("."):
        raise ValueError(f"session: {name!r} is not a plain file name")
    return Path(cfg.paths.raw) / f"{name}.mcap"


@dataclass
class CaptureStats:
    """Counts for the closing summary."""

    frames: int = 0
    board_samples: int = 0
    motor_states: int = 0
    clamped_commands: int = 0
    truth_records: int = 0
    late_ticks: int = 0
    max_lateness_s: float = 0.0
    board_stats: dict[str, int] = field(default_factory=dict)
    #: The motor bus's transaction counts (``retries``...), where the driver keeps them.
    motor_stats: dict[str, int] = field(default_factory=dict)
    stopped_by: str = "completed"
    #: Protocol time of the last tick recorded: the session's recorded duration.
    recorded_s: float = 0.0
    #: The signal that stopped the capture, if one did.
    signum: int | None = None


class CaptureBusy(RuntimeError):
    """Another process is capturing the same session."""


class CaptureIncomplete(RuntimeError):
    """The capture stopped before its protocol ended; the recording was kept as ``.partial``.

    ``summary`` is the run's summary (``path`` is the partial file); ``exit_code`` is what the
    command line exits with (128 + signal number after a signal, else 1).
    """

    def __init__(self, message: str, summary: dict[str, Any], exit_code: int) -> None:
        super().__init__(message)
        self.summary = summary
        self.exit_code = exit_code


@contextlib.contextmanager
def session_lock(out: Path) -> Iterator[None]:
    """Hold ``<session>.mcap.lock`` exclusively while one capture of the session runs.

    ``flock`` dies with its process (even a SIGKILL), so a stale lock file never blocks a
    later capture; the file is removed as the capture ends, however it ends (a rig that fails
    to start included); only a SIGKILLed capture leaves it.
    """

    def refuse(holder: str) -> CaptureBusy:
        return CaptureBusy(
            f"{out}: session {out.stem} is being captured by another process (pid {holder}); "
            "wait for it to finish or choose another session="
        )

    with exclusive_lock(out.with_suffix(".mcap.lock"), refuse):
        yield


def _tendon_goal_ticks(total_deg: float) -> tuple[int, int]:
    _, flexor_mm, extensor_mm = tendon_commands_from_total(total_deg)
    return round(float(ticks_from_mm(flexor_mm))), round(float(ticks_from_mm(extensor_mm)))


def _drain(
    rig: Rig, writer: RecordingWriter, stats: CaptureStats, touch: TouchStop | None = None
) -> list[int]:
    """Write everything the sensors produced since the last tick; return the photodiode counts
    (and hand the fingertip loads to a ``touch`` in progress)."""
    samples = rig.board.read()
    if touch is not None:
        touch.feed(samples)
    _write_board(writer, stats, samples)
    while (frame := rig.camera.read(timeout_s=0.0)) is not None:
        writer.write_frame(frame)
        stats.frames += 1
    if rig.truth is not None:
        records = rig.truth()
        if records:
            writer.write_truth(records)
            stats.truth_records += len(records)
    return [s.photodiode_counts for s in samples]


def _drain_stopped_board(rig: Rig, writer: RecordingWriter, stats: CaptureStats) -> None:
    """Record what a hardware board's reader received after the loop's last read, then count:
    the reader stops with the rig, so the summary's samples equal the board's ``received``."""
    samples: list[Any] = []
    with contextlib.suppress(DeviceError):  # the reader's own fault, already the stop reason
        samples = rig.board.read()
    _write_board(writer, stats, samples)
    _count_devices(rig, stats)


def _write_board(writer: RecordingWriter, stats: CaptureStats, samples: list[Any]) -> None:
    if samples:
        writer.write_board(samples)
        stats.board_samples += len(samples)


def _count_devices(rig: Rig, stats: CaptureStats) -> None:
    """The board's and (where the driver keeps them) the motor bus's counts, as they stand."""
    stats.board_stats = dict(rig.board.stats)
    stats.motor_stats = dict(getattr(rig.motors, "stats", None) or {})


def _write_i0(writer: RecordingWriter, host_time_ns: int, counts: list[int]) -> None:
    # The second half of the rest phase: the first half may still carry the move to rest.
    tail = np.asarray(counts[len(counts) // 2 :], dtype=np.float64)
    writer.write_event(
        host_time_ns,
        "info",
        f"I0 {tail.mean():.1f} counts from {tail.size} rest samples",
        code="i0",
        data={"i0_counts": float(tail.mean()), "n_samples": int(tail.size)},
    )


class TouchStop:
    """A touch's closed loop: the pad retracts once the fingertip cells read ``stop_force_n``,
    so a touch loads the tip lightly wherever the session put it."""

    def __init__(self, stop_force_n: float) -> None:
        self.stop_force_n = stop_force_n
        self.stopped = False
        #: Set once the pad advances: a finger that brushes the backed-off pad on its way to
        #: the posture does not cancel the approach (the detection sees that load instead).
        self.armed = False

    def feed(self, samples: list[Any]) -> None:
        for s in samples:
            if self.armed and math.hypot(s.force_x_n, s.force_z_n) >= self.stop_force_n:
                self.stopped = True


def _touch_stop_n(value: float | None) -> float:
    if value is not None:
        return float(value)
    from rig.config import default_rig

    touch = default_rig().stage.touch
    if touch is None:
        raise ConfigError("rig.stage.touch: the touch routine needs the stage's touch axis")
    return float(touch.stop_force_n)


def _set_frame(rig: Rig, kind: str) -> None:
    """The stage's frame for a segment: the touch routine's is the rig's (rig.touch)."""
    set_frame = getattr(rig.stage, "set_frame", None)
    if set_frame is not None:
        set_frame("touch" if kind == "touch" else "press")


def run_protocol(
    rig: Rig,
    timeline: Timeline,
    writer: RecordingWriter,
    rate_hz: float,
    *,
    progress: bool = True,
    watchdog: StallWatchdog | None = None,
    end_ns: int | None = None,
    touch_stop_n: float | None = None,
) -> CaptureStats:
    """Drive ``rig`` through ``timeline`` at ``rate_hz`` control ticks, recording everything.

    Returns the counts; a device error, a tripped stall ``watchdog`` (which has already stopped
    the motors) or an interrupt ends the loop with what was recorded so far (the caller's
    ``finally`` closes the file). ``end_ns``: the rig has nothing after this host time (a
    replayed recording's last motor state); no tick is due after it. ``touch_stop_n``: the
    fingertip load at which a touch retracts (default the rig config's
    ``stage.touch.stop_force_n``).
    """
    stats = CaptureStats()
    dt_ns = round(1e9 / rate_hz)
    n_ticks = int(np.ceil(timeline.duration_s * rate_hz)) + 1
    t0 = rig.clock.now_ns()
    if end_ns is not None and t0 + (n_ticks - 1) * dt_ns > end_ns:
        n_ticks = max(0, (end_ns - t0) // dt_ns + 1)
        stats.stopped_by = (
            f"end of the replayed recording, {max(0, n_ticks - 1) / rate_hz:.1f} s into the "
            f"protocol's {timeline.duration_s:.1f} s"
        )
    segment: Segment | None = None
    touch: TouchStop | None = None
    retract_mm = last_depth_mm = 0.0
    rest_counts: list[int] = []
    bar = progress_bar(
        total=round(timeline.duration_s, 1), unit="s", desc="capture", disable=not progress
    )
    try:
        for k in range(n_ticks):
            due = t0 + k * dt_ns
            rig.clock.sleep_until_ns(due)
            if watchdog is not None and watchdog.check():
                raise DeviceError(
                    f"sensor stream stalled for more than {watchdog.timeout_s} s; motors stopped"
                )
            lateness_s = (rig.clock.now_ns() - due) / 1e9
            if lateness_s > 1.0 / rate_hz:
                stats.late_ticks += 1
            stats.max_lateness_s = max(stats.max_lateness_s, lateness_s)
            t_s = k / rate_hz
            sp = timeline.setpoint_at(t_s)
            if sp.segment != segment:
                if segment is not None and segment.kind == "rest" and rest_counts:
                    _write_i0(writer, due, rest_counts)
                segment = sp.segment
                writer.write_phase(
                    due,
                    segment.index,
                    segment.kind,
                    name=f"{segment.kind}[{segment.index}]",
                    target={"surface": segment.surface, "frequency_hz": segment.frequency_hz},
                )
                _set_frame(rig, segment.kind)
                rig.stage.set_surface(segment.surface)
                touch = None
                if segment.kind == "touch":
                    touch = TouchStop(_touch_stop_n(touch_stop_n))
                    retract_mm = timeline.setpoint_at(max(segment.end_s - 1e-6, 0.0)).depth_mm
            command = rig.motors.write_goal(*_tendon_goal_ticks(sp.total_deg))
            writer.write_motor_command(command)
            stats.clamped_commands += int(command.clamped)
            # A touch that felt the pad backs off at once (the timeline's retract).
            if touch is not None and sp.depth_mm > last_depth_mm:
                touch.armed = True
            last_depth_mm = sp.depth_mm
            rig.stage.move_to(retract_mm if touch is not None and touch.stopped else sp.depth_mm)
            writer.write_motor_state(rig.motors.read_state())
            stats.motor_states += 1
            stats.recorded_s = t_s  # the tick's motor state is in the file
            writer.write_stage(rig.stage.read_state())
            counts = _drain(rig, writer, stats, touch)
            if segment.kind == "rest":
                rest_counts.extend(counts)
            writer.maybe_flush()
            if k % max(1, int(rate_hz)) == 0:
                bar.n = round(min(t_s, timeline.duration_s), 1)
                bar.refresh()
    except DeviceError as exc:
        stats.stopped_by = f"device error: {exc}"
        writer.write_event(rig.clock.now_ns(), "error", stats.stopped_by)
        log.error("capture stopped: %s", exc)
    except KeyboardInterrupt as exc:
        # RecordingInterrupted (the recording's handler) or pipeline.cli's SIGTERM: each names it
        stats.signum = getattr(exc, "signum", signal.SIGINT)
        stats.stopped_by = f"interrupted by {signal.Signals(stats.signum).name}"
        writer.write_event(rig.clock.now_ns(), "warning", f"capture {stats.stopped_by}")
        log.warning("capture %s; finishing the recording", stats.stopped_by)
    finally:
        bar.close()
    _count_devices(rig, stats)
    return stats


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether the session's recording is missing (a finished recording is never recaptured
    unless ``overwrite=true``)."""
    typed = validate_config(cfg)
    return typed.overwrite or not session_path(typed).exists()


def run(cfg: DictConfig) -> CaptureSummary:
    """Capture one session as configured; return its summary.

    Only a capture that ran its whole protocol takes the final name ``<session>.mcap`` (and
    replaces an existing one with ``overwrite=true``). One stopped by a signal or a device error
    stays ``<session>.mcap.partial``, readable and finished, and :class:`CaptureIncomplete` is
    raised carrying the summary; an existing recording is left untouched. A rig that fails to
    start leaves no file. Two captures of one session at once are refused (:class:`CaptureBusy`).
    """
    typed = validate_config(cfg)
    check_press_surfaces(typed.protocol)  # before any lock, device or recording
    out = session_path(typed)
    out.parent.mkdir(parents=True, exist_ok=True)
    with session_lock(out), live_view(typed, name=f"fibercal capture {out.stem}") as view:
        return _run_locked(cfg, typed, out, view)


def _run_locked(cfg: DictConfig, typed: Config, out: Path, view: Any = None) -> dict[str, Any]:
    if out.exists() and not typed.overwrite:
        raise FileExistsError(f"{out}: session exists; pass overwrite=true to replace it")
    # Record beside the target and rename at the end, so an existing session survives until the
    # new one is complete; the partial file stays readable if the capture dies.
    partial = out.with_suffix(".mcap.partial")
    if partial.exists() and not typed.overwrite:
        raise FileExistsError(
            f"{partial}: an unfinished capture of this session is there ({_partial_cause(partial)}"
            "; readable with pipeline.recording.read_recording, rename it to .mcap to use it); "
            "move it away or pass overwrite=true"
        )
    timeline = build_timeline(typed.protocol, typed.rig.finger, typed.rig.seed, typed.rig.stage)
    rig = make_rig(typed.rig)
    protocol_name, replay_note, end_ns = typed.protocol.name, None, None
    if rig.kind == "playback":
        timeline, protocol_name, replay_note = replayed_protocol(rig, typed, timeline)
        end_ns = rig.motors.end_ns  # type: ignore[attr-defined]
    if typed.capture.realtime and rig.kind == "twin":
        rig.clock = RealtimeClock(rig.clock)
    wall0 = time.perf_counter()
    started = False
    stats: CaptureStats | None = None
    try:
        with (
            # Chunk ages on the rig's clock: simulated on the twin, so a session is cut into
            # the same chunks on every machine; host monotonic time on the hardware.
            RecordingWriter(
                partial, session=out.stem, overwrite=True, tap=view, clock_ns=rig.clock.now_ns
            ) as writer,
            finish_on_signals(writer),
        ):
            rig.start()
            started = True
            try:
                writer.write_session_meta(
                    rig.clock.now_ns(),
                    rig_name=typed.rig.name,
                    rig_kind=rig.kind,
                    protocol=protocol_name,
                    config=cfg,
                    extra={
                        "seed": typed.rig.seed,
                        "duration_s": timeline.duration_s,
                        **_camera_meta(rig),
                    },
                )
                _write_intrinsics(rig, writer)
                watchdog = None
                if typed.rig.hardware is not None and hasattr(rig.board, "last_sample_age_s"):
                    watchdog = StallWatchdog(
                        rig.board, rig.motors, typed.rig.hardware.stall_timeout_s
                    )
                    watchdog.start()  # also covers a loop stuck in a blocking call
                try:
                    stats = run_protocol(
                        rig,
                        timeline,
                        writer,
                        typed.rig.motor.rate_hz,
                        progress=typed.capture.progress,
                        watchdog=watchdog,
                        end_ns=end_ns,
                        touch_stop_n=(
                            typed.rig.stage.touch.stop_force_n if typed.rig.stage.touch else None
                        ),
                    )
                finally:
                    if watchdog is not None:
                        watchdog.stop()
                # What the readers call a complete or a truncated recording.
                writer.write_event(
                    rig.clock.now_ns(),
                    "info" if stats.stopped_by == "completed" else "warning",
                    f"capture ended: {stats.stopped_by}",
                    code=CAPTURE_END,
                    data={
                        "stopped_by": stats.stopped_by,
                        "recorded_s": stats.recorded_s,
                        "protocol_s": timeline.duration_s,
                    },
                )
            finally:
                rig.stop()
                if stats is not None:
                    _drain_stopped_board(rig, writer, stats)
    except OSError as exc:
        if not started:
            partial.unlink(missing_ok=True)
            raise
        # The disk filled, the folder vanished...: the file's own error names no file.
        kept = f"; {out.name} was not replaced" if out.exists() else ""
        raise OSError(
            exc.errno,
            f"capture of {out.stem} failed writing {partial} ({exc.strerror or exc}); what was "
            f"recorded up to the fault is kept there (readable){kept}",
        ) from exc
    except BaseException:
        if not started:  # nothing was recorded: leave no partial to hide the cause on rerun
            partial.unlink(missing_ok=True)
        raise
    assert stats is not None  # run_protocol returned: it catches what stops the loop
    complete = stats.stopped_by == "completed"
    final = out if complete else partial
    if complete:
        os.replace(partial, out)
    wall_s = time.perf_counter() - wall0
    summary = {
        "session": out.stem,
        "path": str(final),
        "complete": complete,
        "rig": rig.kind,
        "protocol": protocol_name,
        "duration_s": round(stats.recorded_s, 3),
        "protocol_duration_s": timeline.duration_s,
        "wall_s": round(wall_s, 2),
        "frames": stats.frames,
        "board_samples": stats.board_samples,
        "motor_states": stats.motor_states,
        "truth_records": stats.truth_records,
        "clamped_commands": stats.clamped_commands,
        "board": stats.board_stats,
        "motors": stats.motor_stats,
        "late_ticks": stats.late_ticks,
        "max_lateness_s": round(stats.max_lateness_s, 4),
        "stopped_by": stats.stopped_by,
        "file_mb": round(final.stat().st_size / 1e6, 2),
    }
    if view is not None:
        summary["live_port"] = view.port
    if replay_note:
        summary["replayed"] = replay_note
    if not complete:
        kept = f"; {out.name} was not replaced" if out.exists() else ""
        raise CaptureIncomplete(
            f"capture of {out.stem} stopped early ({stats.stopped_by}) after "
            f"{stats.recorded_s:.1f} s of the protocol's {timeline.duration_s:.1f} s: kept as "
            f"{partial} (rename it to {out.name} to use it){kept}",
            summary,
            128 + stats.signum if stats.signum is not None else 1,
        )
    return summary


def _write_intrinsics(rig: Rig, writer: RecordingWriter) -> None:
    """The camera's intrinsics, or a warning event where it has none (a replayed recording
    without a readable calibration): the frames are recorded all the same."""
    try:
        calibration = rig.camera.calibration()
    except DeviceError as exc:
        log.warning("%s", exc)
        writer.write_event(rig.clock.now_ns(), "warning", f"camera: {exc}", code="no_intrinsics")
        return
    writer.write_calibration(calibration, rig.clock.now_ns())


def _camera_meta(rig: Rig) -> dict[str, Any]:
    """``{"camera": ...}``: what a real camera was set to (mode, colour controls as read
    back), for the cameras that say (``session_meta``); nothing for the others."""
    describe = getattr(rig.camera, "session_meta", None)
    return {"camera": describe()} if callable(describe) else {}


def replayed_protocol(rig: Rig, typed: Config, configured: Timeline) -> tuple[Timeline, str, str]:
    """What a playback replays: the protocol its recording was captured with (from its session
    meta, with the recorded seed), whatever ``protocol=`` says; and a note that says so.

    Raises a ``ValueError`` naming the file when the recording does not say its protocol.
    """
    recording = rig.motors.recording  # type: ignore[attr-defined]
    session = recording.session
    recorded = (session.get("config") or {}).get("protocol")
    if not isinstance(recorded, dict):
        raise ValueError(
            f"rig.playback_path: {recording.path} does not say which protocol it recorded "
            "(no protocol in its /session/meta config); it cannot be replayed"
        )
    try:
        protocol = from_dict(ProtocolConfig, recorded, "protocol")
        validate(protocol, "protocol")
    except (ConfigError, TypeError, ValueError) as exc:
        raise ValueError(
            f"rig.playback_path: {recording.path}: its recorded protocol is not one this "
            f"fibercal can run ({exc})"
        ) from exc
    seed = int((session.get("extra") or {}).get("seed", typed.rig.seed))
    timeline = build_timeline(protocol, typed.rig.finger, seed, typed.rig.stage)
    note = (
        f"{recording.path} replayed with the protocol it was recorded with, {protocol.name} "
        f"({timeline.duration_s:.1f} s, seed {seed})"
    )
    if protocol.name != typed.protocol.name or timeline.duration_s != configured.duration_s:
        note += f", not protocol={typed.protocol.name} ({configured.duration_s:.1f} s)"
        log.warning("%s", note)
    return timeline, protocol.name, note


def _partial_cause(partial: Path) -> str:
    """How an earlier capture left ``partial``, from its own events (for the refusal message)."""
    from pipeline.recording.reader import read_recording

    try:
        rec = read_recording(partial)
    except Exception as exc:  # a partial too damaged to read still must not be overwritten
        return f"unreadable: {exc}"
    errors = rec.events[rec.events["level"] == "error"]["text"] if len(rec.events) else []
    if len(errors):
        return f"it stopped on: {errors.iloc[-1]}"
    return rec.truncation or "it ended without saying why"


def format_summary(summary: CaptureSummary) -> str:
    """One readable block for the end of a capture."""
    board = summary["board"]
    drops = board.get("corrupt", 0) + board.get("missing", 0)
    retries = summary.get("motors", {}).get("retries", 0)
    return (
        f"session {summary['session']} -> {summary['path']} ({summary['file_mb']} MB)\n"
        f"  {summary['protocol']} on {summary['rig']}: {summary['duration_s']:.1f} s of "
        f"{summary['protocol_duration_s']:.1f} s recorded in {summary['wall_s']:.1f} s wall, "
        f"stopped: {summary['stopped_by']}\n"
        f"  frames {summary['frames']}, board samples {summary['board_samples']} "
        f"(drops {drops}), motor states {summary['motor_states']}, "
        f"clamped commands {summary['clamped_commands']}, late ticks {summary['late_ticks']}"
        + (f", motor retries {retries}" if retries else "")
        + (f"\n  replay: {summary['replayed']}" if summary.get("replayed") else "")
    )
