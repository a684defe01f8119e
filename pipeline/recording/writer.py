"""Crash-safe MCAP writer of a fibercal session (format: :mod:`pipeline.recording.records`).

The MCAP writer keeps its open chunk in memory, so a killed process loses that chunk. Chunks are
therefore closed by *age* (``flush_interval_s``, default 0.5 s, on the writer's clock: host
monotonic time, or the rig's clock in a capture, simulated on the twin) as well as by size,
using ``mcap.writer.Writer.flush()`` (mcap >= 1.6: finishes the chunk in progress and flushes
the stream). After a SIGKILL the OS still holds every flushed byte, so the file is readable up
to the last closed chunk; ``fsync=True`` also survives power loss, at a cost per chunk.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from mcap.writer import CompressionType, Writer

from pipeline.recording import records as rec
from rig.interfaces import (
    BoardSample,
    CameraCalibration,
    ColorFrame,
    MotorCommand,
    MotorState,
    StageState,
)

#: ``"none"``, ``"lz4"``, ``"zstd"``.
_COMPRESSION = {c.name.lower(): c for c in CompressionType}


# --------------------------------------------------------------------------------------------
# SIGINT/SIGTERM as a clean shutdown, so a killed capture still finishes its recording.


class RecordingInterrupted(KeyboardInterrupt):
    """Raised by :func:`finish_on_signals` when SIGINT/SIGTERM arrives; a ``KeyboardInterrupt``
    so that capture loops already handling Ctrl-C handle ``kill`` the same way."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


class RecordingWriter:
    """Write one session to ``path`` as a chunked, compressed MCAP file.

    Parameters
    ----------
    path
        Output file; its parent folder is created. An existing file is refused unless
        ``overwrite``.
    session
        Session name, stored in ``/session/meta``.
    chunk_size
        Bytes of uncompressed messages after which a chunk is closed.
    flush_interval_s
        Age after which the open chunk is closed and flushed: the most a killed
        writer can lose (plus the time since the last write).
    compression
        ``"lz4"`` (default), ``"zstd"`` or ``"none"``; both codecs ship with ``mcap``. JPEG
        frames, nearly all the bytes, do not compress, so zstd saves ~2 % of the file for ~3x
        the writer CPU (``benchmarks/bench_recording.py``); lz4 still shrinks the JSON sensor
        topics ~3.5x. Use ``"zstd"`` to archive (8x on sensor-only files).
    fsync
        Also ``os.fsync`` after each chunk (survives power loss, not only a killed process).
    board_layout
        ``"sample"`` (default): one ``/board/samples`` message per board sample; ``"batch"``:
        one message of column arrays per :meth:`write_board` call, as schema version 1 wrote
        them (for comparisons; the reader reads both).
    tap
        Also hands every message, as written, to ``tap.publish(topic, data, log_time_ns)``
        (the live view, :mod:`pipeline.live`); it must return at once and never raise.
    clock_ns
        The clock chunk ages are read on (default ``time.monotonic_ns``). A capture passes the
        rig's clock: on the twin that is simulated time, so the same session is cut into the
        same chunks on every machine, however loaded.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "s.mcap"
    >>> with RecordingWriter(path, session="demo") as w:
    ...     w.write_event(1_000, "info", "phase rest start", code="phase")
    >>> path.stat().st_size > 0
    True
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        session: str,
        chunk_size: int = 4 * 1024 * 1024,
        flush_interval_s: float = 0.5,
        compression: str = "lz4",
        fsync: bool = False,
        overwrite: bool = False,
        board_layout: str = "sample",
        tap: Any = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if board_layout not in ("sample", "batch"):
            raise ValueError(f"board_layout: 'sample' or 'batch', got {board_layout!r}")
        if compression not in _COMPRESSION:
            raise ValueError(
                f"compression: expected one of {sorted(_COMPRESSION)}, got {compression!r}"
            )
        if flush_interval_s <= 0:
            raise ValueError(f"flush_interval_s: must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        self.session = session
        self.flush_interval_s = float(flush_interval_s)
        self._clock_ns = clock_ns
        self._flush_interval_ns = int(self.flush_interval_s * 1e9)
        self.fsync = fsync
        self.board_layout = board_layout
        self.tap = tap
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115 - closed in close()
        self._mcap = Writer(
            self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression]
        )
        self._mcap.start(profile="", library=f"fibercal/{rec.software_version()}")
        self._channels: dict[str, int] = {}
        self._lock = threading.RLock()
        self._chunk_opened_ns: int | None = None
        self._last_log_time_ns = 0
        self._closed = False
        self.message_count = 0
        #: Set by :func:`finish_on_signals` while a write is in progress, raised after it.
        self._busy = False
        self._pending_signal: int | None = None

    # -- plumbing -------------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            spec = rec.TOPICS[topic]
            if topic == rec.TOPIC_BOARD and self.board_layout == "batch":
                spec = rec.BOARD_BATCH_SPEC
            sid = self._mcap.register_schema(
                spec.schema_name, spec.schema_encoding, spec.schema_data
            )
            meta = {"fibercal_schema_version": str(rec.SCHEMA_VERSION)}
            cid = self._mcap.register_channel(topic, spec.message_encoding, sid, meta)
            self._channels[topic] = cid
        return cid

    def _add(self, topic: str, log_time_ns: int, data: bytes) -> None:
        with self._lock:
            if self._closed:
                raise rec.RecordingError(f"{self.path}: {topic}: writer is closed")
            with self._signals_deferred():
                t = int(log_time_ns)
                self._mcap.add_message(self._channel(topic), t, data, t)
                self.message_count += 1
                if self.tap is not None:
                    self.tap.publish(topic, data, t)
                self._last_log_time_ns = max(self._last_log_time_ns, t)
                now_ns = self._clock_ns()
                if self._chunk_opened_ns is None:
                    self._chunk_opened_ns = now_ns
                elif now_ns - self._chunk_opened_ns >= self._flush_interval_ns:
                    self._flush_chunk()

    @contextlib.contextmanager
    def _signals_deferred(self) -> Iterator[None]:
        """A signal arriving inside waits until the block is done, so the open chunk is never
        left half-built (:func:`finish_on_signals`); it is raised as the block ends."""
        self._busy = True
        try:
            yield
        finally:
            self._busy = False
        if self._pending_signal is not None:
            signum, self._pending_signal = self._pending_signal, None
            raise RecordingInterrupted(signum)

    def _flush_chunk(self) -> None:
        self._mcap.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self._chunk_opened_ns = None

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS now (e.g. from an idle capture loop)."""
        with self._lock:
            if self._closed:
                return
            with self._signals_deferred():
                self._flush_chunk()

    def maybe_flush(self) -> None:
        """Flush if the open chunk is older than ``flush_interval_s``; cheap, call every tick."""
        opened = self._chunk_opened_ns
        if opened is not None and self._clock_ns() - opened >= self._flush_interval_ns:
            self.flush()

    # -- topics ---------------------------------------------------------------------------
    def write_session_meta(
        self,
        host_time_ns: int,
        *,
        rig_name: str,
        rig_kind: str,
        protocol: str,
        config: Any = None,
        i0_counts: float | None = None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        """Write the one ``/session/meta`` message.

        ``config`` is the resolved config: an OmegaConf node, a dict, or JSON/YAML text. I0 may
        also come later as ``write_event(..., code="i0", data={"i0_counts": ...})``.
        """
        if config is not None and not isinstance(config, str):
            from omegaconf import OmegaConf  # only here: recording needs no Hydra otherwise

            config = OmegaConf.to_container(OmegaConf.create(config), resolve=True)
            config = json.dumps({k: v for k, v in config.items() if k != "hydra"})  # type: ignore[union-attr]
        wall_ns = time.time_ns()
        payload = {
            "session": self.session,
            "rig_name": rig_name,
            "rig_kind": rig_kind,
            "protocol": protocol,
            "software_version": rec.software_version(),
            "schema_version": rec.SCHEMA_VERSION,
            "start_wall_time_ns": wall_ns,
            "start_wall_time_iso": datetime.datetime.fromtimestamp(
                wall_ns / 1e9, datetime.UTC
            ).isoformat(timespec="milliseconds"),
            "host_time_ns": int(host_time_ns),
            "config_json": config or "",
            "i0_counts": None if i0_counts is None else float(i0_counts),
            "extra": extra or {},
        }
        self._add(rec.TOPIC_SESSION, host_time_ns, rec.encode_json(payload))

    def write_calibration(self, calibration: CameraCalibration, host_time_ns: int = 0) -> None:
        """Write the colour camera's intrinsics as ``foxglove.CameraCalibration``."""
        self._add(
            rec.TOPIC_CALIBRATION, host_time_ns, rec.encode_calibration(host_time_ns, calibration)
        )

    def write_frame(self, frame: ColorFrame) -> None:
        """Write one JPEG frame unchanged, then its ``/camera/color/meta`` companion."""
        if frame.encoding != "jpeg":
            raise rec.RecordingError(
                f"{self.path}: {rec.TOPIC_COLOR}: field encoding: only 'jpeg' frames are recorded, "
                f"got {frame.encoding!r} (frame {frame.index})"
            )
        t = frame.host_time_ns
        self._add(rec.TOPIC_COLOR, t, rec.encode_image(t, frame.data))
        meta = {
            "index": frame.index,
            "device_time_us": frame.device_time_us,
            "host_time_ns": t,
            "width": frame.width,
            "height": frame.height,
            "encoding": frame.encoding,
        }
        self._add(rec.TOPIC_COLOR_META, t, rec.encode_json(meta))

    def write_board(self, samples: Sequence[BoardSample]) -> None:
        """Write board samples, one message each at its host time (nothing if empty); with
        ``board_layout="batch"``, one message of column arrays at the first one's."""
        if not samples:
            return
        if self.board_layout == "batch":
            payload = {k: [getattr(s, k) for s in samples] for k in rec.BOARD_FIELDS}
            self._add(rec.TOPIC_BOARD, samples[0].host_time_ns, rec.encode_json(payload))
            return
        for s in samples:
            self._add(rec.TOPIC_BOARD, s.host_time_ns, rec.encode_board_sample(s))

    def write_motor_state(self, state: MotorState) -> None:
        """Write one motor sync read."""
        self._add(rec.TOPIC_MOTOR_STATE, state.host_time_ns, rec.encode_json(asdict(state)))

    def write_motor_command(self, command: MotorCommand) -> None:
        """Write the goal positions actually sent (after clamping)."""
        self._add(rec.TOPIC_MOTOR_COMMAND, command.host_time_ns, rec.encode_json(asdict(command)))

    def write_stage(self, state: StageState) -> None:
        """Write one stage state."""
        self._add(rec.TOPIC_STAGE, state.host_time_ns, rec.encode_json(asdict(state)))

    def write_event(
        self,
        host_time_ns: int,
        level: str,
        text: str,
        *,
        code: str = "",
        data: dict[str, Any] | None = None,
    ) -> None:
        """Write an event (phase change, fault, clamp...); ``level`` in ``EVENT_LEVELS``."""
        if level not in rec.EVENT_LEVELS:
            raise ValueError(
                f"{rec.TOPIC_EVENTS}: field level: expected one of {rec.EVENT_LEVELS}, "
                f"got {level!r}"
            )
        payload = {"host_time_ns": int(host_time_ns), "level": level, "text": text, "code": code}
        payload["data"] = data or {}
        self._add(rec.TOPIC_EVENTS, host_time_ns, rec.encode_json(payload))

    def write_phase(
        self,
        host_time_ns: int,
        index: int,
        kind: str,
        *,
        name: str = "",
        target: dict[str, Any] | None = None,
    ) -> None:
        """Write a protocol phase change (index, kind, free-form target such as total_deg)."""
        payload = {"host_time_ns": int(host_time_ns), "index": int(index), "kind": kind}
        payload |= {"name": name, "target": target or {}}
        self._add(rec.TOPIC_PHASE, host_time_ns, rec.encode_json(payload))

    def write_truth(
        self, records: Sequence[dict[str, Any]], host_time_ns: int | None = None
    ) -> None:
        """Write twin ground-truth records as one message of column arrays (nothing if empty).

        The log time is ``host_time_ns`` or else the first record's ``t_ns``. Keys missing from
        some records are stored as ``None``.
        """
        if not records:
            return
        if host_time_ns is None:
            if "t_ns" not in records[0]:
                raise rec.RecordingError(
                    f"{self.path}: {rec.TOPIC_TRUTH}: field t_ns missing; pass host_time_ns"
                )
            host_time_ns = int(records[0]["t_ns"])
        keys = list(dict.fromkeys(k for r in records for k in r))
        payload = {k: [_plain(r.get(k)) for r in records] for k in keys}
        self._add(rec.TOPIC_TRUTH, host_time_ns, rec.encode_json(payload))

    # -- lifetime -------------------------------------------------------------------------
    def close(self) -> None:
        """Finish the file (last chunk, summary, indexes, footer) and close it; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._mcap.finish()
                self._file.flush()
                if self.fsync:
                    os.fsync(self._file.fileno())
            finally:
                self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        # A device error or interrupt still finishes the file; say why in /events first.
        if exc is not None:
            self._note_stop(exc)
        self.close()

    def _note_stop(self, exc: BaseException) -> None:
        if self._closed:
            return
        level = "info" if isinstance(exc, KeyboardInterrupt) else "error"
        with contextlib.suppress(Exception):
            t = self._last_log_time_ns
            self.write_event(t, level, f"recording stopped: {exc!r}", code="stop")


def _plain(value: Any) -> Any:
    # numpy scalars are not JSON serialisable; .item() turns them into Python numbers.
    return value.item() if hasattr(value, "item") else value


@contextlib.contextmanager
def finish_on_signals(
    writer: RecordingWriter | None = None,
    signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
) -> Iterator[None]:
    """Turn SIGINT/SIGTERM into :class:`RecordingInterrupted` so ``finally`` blocks run.

    The first signal raises in the main thread (deferred until a write in progress has
    completed, so the open chunk is never left half-built); later ones are ignored so that a
    second Ctrl-C cannot interrupt finishing the file. On exit, ``writer`` (if given) is closed
    and the previous handlers are restored. Call from the main thread.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "s.mcap"
    >>> from pipeline.recording import RecordingWriter
    >>> with RecordingWriter(path, session="demo") as w, finish_on_signals(w):
    ...     pass  # capture loop
    """
    fired = False

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal fired
        if fired:
            return
        fired = True
        if writer is not None and writer._busy:
            writer._pending_signal = signum
            return
        raise RecordingInterrupted(signum)

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    except BaseException as exc:
        if writer is not None:
            writer._note_stop(exc)
        raise
    finally:
        try:
            if writer is not None:
                writer.close()
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
