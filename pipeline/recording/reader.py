"""Read a fibercal MCAP recording, finished or not (format: :mod:`pipeline.recording.records`).

Every read is one sequential pass over the records (``mcap.stream_reader.StreamReader`` with
``emit_chunks=True``), so the same code reads a finished file and one whose writer was killed:
there is no footer or summary to rely on, and the pass stops cleanly at a truncated tail. A chunk
that fails to decompress or fails its CRC is skipped with a warning, and reading continues.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections import deque
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from pipeline.recording import records as rec
from rig.interfaces import CameraCalibration

if TYPE_CHECKING:
    import pandas as pd

#: Columns of each table (also those of an empty table, so code can treat sessions alike).
COLUMNS: dict[str, tuple[str, ...]] = {
    rec.TOPIC_BOARD: rec.BOARD_FIELDS,
    rec.TOPIC_COLOR_META: ("index", "device_time_us", "host_time_ns", "width", "height"),
    rec.TOPIC_MOTOR_STATE: (
        *("device_time_ms", "host_time_ns", "flexor_ticks", "extensor_ticks"),
        *("flexor_load", "extensor_load"),
    ),
    rec.TOPIC_MOTOR_COMMAND: ("host_time_ns", "flexor_ticks", "extensor_ticks", "clamped"),
    rec.TOPIC_STAGE: ("device_time_ms", "host_time_ns", "position_mm", "target_mm", "surface"),
    rec.TOPIC_EVENTS: ("host_time_ns", "level", "text", "code", "data"),
    rec.TOPIC_PHASE: ("host_time_ns", "index", "kind", "name", "target"),
    rec.TOPIC_TRUTH: (),
}
_BATCHED = (rec.TOPIC_BOARD, rec.TOPIC_TRUTH)
#: ``/events`` code of the capture's closing event (written by :mod:`pipeline.capture`).
CAPTURE_END = "capture_end"
#: Motor states may end this far short of the protocol's duration in a complete recording.
_SPAN_TOLERANCE_S = 0.5


class FrameRecord(NamedTuple):
    """One recorded colour frame: the camera's JPEG bytes as they were given."""

    index: int
    host_time_ns: int
    device_time_us: int
    jpeg: bytes


@dataclass
class _ScanStatus:
    finished: bool = False
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)


def _scan(path: Path, status: _ScanStatus) -> Iterator[tuple[str, Message]]:
    """Yield ``(topic, message)`` in file order; stop quietly at a truncated tail."""
    if not path.exists():
        raise rec.RecordingError(f"{path}: no such recording")
    if path.stat().st_size == 0:
        raise rec.RecordingError(f"{path}: empty file (0 bytes), not an MCAP recording")
    topics = _summary_topics(path)  # a finished file names every channel, even in a bad chunk

    def handle(record: Any) -> Iterator[tuple[str, Message]]:
        if isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message):
            yield topics.get(record.channel_id, f"<channel {record.channel_id}>"), record

    with open(path, "rb") as stream:
        # No record is longer than the file: a damaged length field must not allocate gigabytes.
        limit = max(path.stat().st_size, 1)
        records = StreamReader(stream, emit_chunks=True, record_size_limit=limit).records
        try:
            for record in records:
                if isinstance(record, Chunk):
                    try:
                        inner = _chunk_records(record)
                    except Exception as exc:
                        status.warnings.append(
                            f"{path}: skipped a corrupt chunk ({record.message_start_time}-"
                            f"{record.message_end_time} ns): {exc}"
                        )
                        continue
                    for item in inner:
                        yield from handle(item)
                elif isinstance(record, Footer):
                    status.finished = True
                else:
                    yield from handle(record)
        except InvalidMagic as exc:
            if status.finished:  # footer read, final magic damaged: every record is in
                status.truncated = True
                return
            raise rec.RecordingError(f"{path}: not an MCAP file ({exc})") from exc
        except (EndOfFile, struct.error, McapError, UnicodeDecodeError):
            # A killed writer leaves a partial record at the end: everything before it is whole.
            status.truncated = True
        except (MemoryError, OverflowError):
            # A damaged length inside a record (mcap then asks the file for that many bytes):
            # the records before it are whole, nothing after it can be found.
            status.truncated = True
            status.warnings.append(f"{path}: a damaged record length; read up to it")


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_records(chunk: Chunk) -> list[Channel | Message | Schema]:
    """The Channel, Schema and Message records of a chunk, its CRC checked.

    What ``mcap.stream_reader.breakup_chunk(chunk, validate_crc=True)`` returns, with messages
    cut from the decompressed bytes by offset: the library reads each field through a stream
    wrapper, which costs more than decompressing a recording's chunks. Raises on a record that
    runs past the chunk's end (the caller skips the chunk as corrupt).
    """
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(size) if size else b""
    out: list[Channel | Message | Schema] = []
    pos, head = 0, _RECORD_HEAD.size
    while pos < size:
        opcode, length = _RECORD_HEAD.unpack_from(data, pos)
        start, end = pos + head, pos + head + length
        if end > size:
            raise ValueError(f"a record of {length} bytes at offset {pos} runs past the chunk")
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, start)
            out.append(
                Message(
                    channel_id=channel_id,
                    sequence=sequence,
                    log_time=log_time,
                    publish_time=publish_time,
                    data=data[start + _MESSAGE_HEAD.size : end],
                )
            )
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            kind = Channel if opcode == Opcode.CHANNEL else Schema
            out.append(kind.read(ReadDataStream(BytesIO(data[start:end]))))
        pos = end
    return out


def _summary_topics(path: Path) -> dict[int, str]:
    try:
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
    except Exception:
        return {}
    return {} if summary is None else {c.id: c.topic for c in summary.channels.values()}


def _table(topic: str, rows: list[dict[str, Any]]) -> pd.DataFrame:
    # pandas only where a recording is read into tables: capture, which writes recordings,
    # imports this package and should not pay pandas' start-up.
    import pandas as pd

    if topic == rec.TOPIC_BOARD and rows:
        singles = [not isinstance(r.get("seq"), list) for r in rows]
        if all(singles):  # one message per sample (schema version 2)
            return pd.DataFrame(rows, columns=list(COLUMNS[topic]))
        # Version 1's batches (a mix is never written; read it in file order all the same).
        rows = [
            {k: [v] for k, v in r.items()} if one else r
            for r, one in zip(rows, singles, strict=True)
        ]
    if topic in _BATCHED:
        if not rows:
            return pd.DataFrame({c: [] for c in COLUMNS[topic]})
        keys = list(dict.fromkeys(k for r in rows for k in r))
        # Batches of different record kinds (twin truth) lack each other's keys: their lengths
        # are taken once, and a filler built only where a key is absent.
        lens = [_len(r) for r in rows]
        # Board recordings from before the tendon load cell lack its column: it reads as NaN.
        keys += [k for k in COLUMNS[topic] if k not in keys]
        cols = {
            k: _column([r[k] if k in r else [None] * n for r, n in zip(rows, lens, strict=True)])
            for k in keys
        }
        return pd.DataFrame(cols)
    columns = COLUMNS.get(topic, ())
    df = pd.DataFrame(rows) if rows else pd.DataFrame({c: [] for c in columns})
    return df[[c for c in columns if c in df.columns] + [c for c in df.columns if c not in columns]]


#: Item types of a JSON column that stacks into one array in one call (see :func:`_column`).
_SCALARS = frozenset({int, float, bool, str, type(None)})


def _column(parts: list[list[Any]]) -> Any:
    """One column from per-message lists; a field holding lists (a vector per sample) stays a
    column of lists rather than failing to stack with the scalar fields."""
    if parts and all(type(p) is list and p for p in parts):
        flat = [item for p in parts for item in p]
        kinds = set(map(type, flat))
        if kinds & {list, dict}:
            return flat
        # Scalars only: one conversion of the whole column gives what stacking the parts'
        # arrays gives (None fillers make it an object column of the items themselves), at a
        # fraction of the cost (a twin's truth has ~40 keys in thousands of messages).
        if kinds <= _SCALARS:
            return np.array(flat, dtype=object) if type(None) in kinds else np.asarray(flat)
    return _column_by_part(parts)


def _column_by_part(parts: list[list[Any]]) -> Any:
    arrays = []
    for p in parts:
        try:
            a = np.asarray(p)
        except ValueError:  # ragged vectors
            return [item for p in parts for item in p]
        # Only object parts (None fillers, dicts) need a look at their items.
        if a.ndim != 1 or (a.dtype == object and any(isinstance(i, list | dict) for i in p)):
            return [item for p in parts for item in p]
        arrays.append(a)
    return np.concatenate(arrays)


def _len(batch: dict[str, Any]) -> int:
    return max((len(v) for v in batch.values()), default=0)


@dataclass
class Recording:
    """Everything in one recording except the image bytes (see :meth:`iter_frames`).

    Attributes
    ----------
    tables
        One DataFrame per JSON topic, columns as in :data:`COLUMNS` (board samples and twin
        truth flattened to one row per sample); ``frames`` is ``/camera/color/meta``.
    session
        The ``/session/meta`` payload (``config_json`` parsed into ``config``), or ``{}``.
    recovered
        True when the file was never finished (no footer) or had a damaged tail.
    """

    path: Path
    session: dict[str, Any]
    calibration: CameraCalibration | None
    tables: dict[str, pd.DataFrame]
    message_counts: dict[str, int]
    recovered: bool
    warnings: list[str]
    time_span_ns: tuple[int, int] | None

    @property
    def n_messages(self) -> int:
        """Messages read, over all topics."""
        return sum(self.message_counts.values())

    def table(self, topic: str) -> pd.DataFrame:
        """The DataFrame of ``topic``; raises :class:`RecordingError` if it holds no messages."""
        if not self.message_counts.get(topic):
            known = sorted(t for t, n in self.message_counts.items() if n)
            raise rec.RecordingError(f"{self.path}: topic {topic} has no messages (has: {known})")
        return self.tables[topic]

    board = property(lambda self: self.tables[rec.TOPIC_BOARD], doc="Board samples.")
    frames = property(lambda self: self.tables[rec.TOPIC_COLOR_META], doc="Frame metadata.")
    motor_state = property(lambda self: self.tables[rec.TOPIC_MOTOR_STATE], doc="Motor states.")
    motor_command = property(lambda self: self.tables[rec.TOPIC_MOTOR_COMMAND], doc="Commands.")
    stage = property(lambda self: self.tables[rec.TOPIC_STAGE], doc="Stage states.")
    events = property(lambda self: self.tables[rec.TOPIC_EVENTS], doc="Events.")
    phases = property(lambda self: self.tables[rec.TOPIC_PHASE], doc="Protocol phases.")
    truth = property(lambda self: self.tables[rec.TOPIC_TRUTH], doc="Twin ground truth.")

    @property
    def i0_counts(self) -> float | None:
        """I0 from the session meta, else from the last ``code="i0"`` event, else None."""
        if self.session.get("i0_counts") is not None:
            return float(self.session["i0_counts"])
        ev = self.events
        hits = [d.get("i0_counts") for d in ev["data"][ev["code"] == "i0"]] if len(ev) else []
        return float(hits[-1]) if hits and hits[-1] is not None else None

    @property
    def truncation(self) -> str | None:
        """Why this recording is shorter than its capture meant to make it, or None.

        Truncated means: never finished (the writer was killed, or the tail is damaged); or the
        capture's closing ``capture_end`` event says it stopped early; or, for files without
        that event, the motor states span less than the protocol duration in the session meta.
        """
        if self.recovered:
            return "unfinished file (the capture was killed or its tail is damaged)"
        ev = self.events
        if len(ev):
            ends = [d for d in ev["data"][ev["code"] == CAPTURE_END] if isinstance(d, dict)]
            if ends:
                end = ends[-1]
                if end.get("stopped_by", "completed") == "completed":
                    return None
                return (
                    f"capture stopped early ({end.get('stopped_by')}): "
                    f"{float(end.get('recorded_s', math.nan)):.1f} s of the protocol's "
                    f"{float(end.get('protocol_s', math.nan)):.1f} s"
                )
        protocol_s = (self.session.get("extra") or {}).get("duration_s")
        t = self.motor_state["host_time_ns"].to_numpy()
        if protocol_s is not None and t.size:
            span_s = float(t.max() - t.min()) / 1e9
            if span_s < float(protocol_s) - _SPAN_TOLERANCE_S:
                return f"covers {span_s:.1f} s of the protocol's {float(protocol_s):.1f} s"
        return None

    def iter_frames(self) -> Iterator[FrameRecord]:
        """Yield frames in recorded order, reading the file again (one frame in memory at once)."""
        meta: dict[int, list[tuple[int, int]]] = {}
        for i, t, d in self.frames[["index", "host_time_ns", "device_time_us"]].itertuples(False):
            meta.setdefault(int(t), []).append((int(i), int(d)))
        for topic, msg in _scan(self.path, _ScanStatus()):
            if topic != rec.TOPIC_COLOR:
                continue
            pending = meta.get(msg.log_time)
            if not pending:  # image written but its meta lost at the tail
                continue
            index, device_us = pending.pop(0)
            yield FrameRecord(index, msg.log_time, device_us, rec.decode_image(msg.data))


#: Frames whose ``/camera/color/meta`` has not come yet are held at most this many deep in a
#: :class:`RecordingScan`; the writer puts each meta right after its image, so only a meta lost
#: to a damaged chunk leaves its image at the head this long (it is then dropped, as
#: :meth:`Recording.iter_frames` drops it).
MAX_HELD_FRAMES = 256


class RecordingScan:
    """One pass over a recording that yields its frames as it meets them and builds the rest.

    Iterating yields :class:`FrameRecord` in recorded order, exactly the frames
    :meth:`Recording.iter_frames` yields (an image is yielded once its ``/camera/color/meta``
    has been read; one whose meta never comes is dropped). When the pass is over,
    :attr:`recording` holds what :func:`read_recording` returns. A stage that needs every frame
    and the tables (extract) thus decompresses and parses the file once instead of twice, and
    can start on the first frames before the last chunk is read.

    Raises
    ------
    RecordingError
        As :func:`read_recording`, from the iteration.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        images: bool = True,
        tables: Collection[str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.images = images
        #: JSON topics whose messages are decoded into tables (None: all); the others are
        #: counted in ``message_counts`` and their tables left empty.
        self.tables = None if tables is None else frozenset(tables) | {rec.TOPIC_COLOR_META}
        self._parts: dict[str, Any] | None = None
        self._recording: Recording | None = None

    @property
    def recording(self) -> Recording:
        """The :class:`Recording` of the finished pass (its tables are built on first use, so
        a caller can build them while other work, such as detection, goes on)."""
        if self._recording is None:
            if self._parts is None:
                raise RuntimeError(f"{self.path}: the scan has not run to its end yet")
            parts = self._parts
            parts["tables"] = {t: _table(t, r) for t, r in parts["tables"].items()}
            self._recording = Recording(**parts)
        return self._recording

    def __iter__(self) -> Iterator[FrameRecord]:
        path = self.path
        status = _ScanStatus()
        rows: dict[str, list[dict[str, Any]]] = {t: [] for t in COLUMNS}
        counts: dict[str, int] = {}
        session: dict[str, Any] = {}
        calibration = None
        t_min = t_max = None
        # Images waiting for their meta, and metas waiting for their image, by log time.
        held: deque[tuple[int, bytes]] = deque()
        metas: dict[int, list[tuple[int, int]]] = {}
        for topic, msg in _scan(path, status):
            counts[topic] = counts.get(topic, 0) + 1
            t_min = msg.log_time if t_min is None else min(t_min, msg.log_time)
            t_max = msg.log_time if t_max is None else max(t_max, msg.log_time)
            if topic == rec.TOPIC_COLOR:
                if self.images:
                    held.append((msg.log_time, msg.data))
                    if len(held) > MAX_HELD_FRAMES and not metas.get(held[0][0]):
                        held.popleft()  # its meta was lost
                continue
            try:
                if topic == rec.TOPIC_CALIBRATION:
                    calibration = rec.decode_calibration(msg.data)
                elif topic == rec.TOPIC_SESSION:
                    session = json.loads(msg.data)
                elif topic in rows:
                    if self.tables is not None and topic not in self.tables:
                        continue
                    row = json.loads(msg.data)
                    rows[topic].append(row)
                    if topic == rec.TOPIC_COLOR_META and self.images:
                        meta = (int(row["index"]), int(row["device_time_us"]))
                        metas.setdefault(int(row["host_time_ns"]), []).append(meta)
                else:
                    status.warnings.append(f"{path}: topic {topic}: unknown, ignored")
            except (ValueError, TypeError, KeyError, DecodeError) as exc:
                raise rec.RecordingError(
                    f"{path}: topic {topic}: message at log time {msg.log_time} ns does not "
                    f"decode: {exc}"
                ) from exc
            while held and metas.get(held[0][0]):
                yield self._frame(held.popleft(), metas)
        for item in held:  # the tail: a meta read before its image, or none at all
            if metas.get(item[0]):
                yield self._frame(item, metas)
        if session.get("config_json"):
            try:
                session["config"] = json.loads(session["config_json"])
            except ValueError:  # given as YAML text: keep it as text
                session["config"] = session["config_json"]
        self._parts = {
            "path": path,
            "session": session,
            "calibration": calibration,
            "tables": rows,
            "message_counts": counts,
            "recovered": status.truncated or not status.finished,
            "warnings": status.warnings,
            "time_span_ns": None if t_min is None else (int(t_min), int(t_max)),
        }

    def _frame(
        self, item: tuple[int, bytes], metas: dict[int, list[tuple[int, int]]]
    ) -> FrameRecord:
        log_time, data = item
        index, device_us = metas[log_time].pop(0)
        return FrameRecord(index, log_time, device_us, rec.decode_image(data))


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read every complete record of ``path``, finished or not (image bytes are left unread:
    :meth:`Recording.iter_frames`, or a :class:`RecordingScan` for frames and tables at once).

    Raises
    ------
    RecordingError
        The file is missing, empty, not MCAP, or a message does not decode (naming the file,
        topic and log time).
    """
    scan = RecordingScan(path, images=False)
    for _ in scan:
        pass
    return scan.recording


def read_session_recording(
    path: str | os.PathLike[str], session: str, error: type[ValueError]
) -> Recording:
    """:func:`read_recording`, its errors re-raised as ``error`` naming the session."""
    try:
        return read_recording(path)
    except rec.RecordingError as exc:
        raise error(f"{session}: {exc}") from exc
