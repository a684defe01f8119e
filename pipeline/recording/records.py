"""The recording format of fibercal: one MCAP file per session, its topics and their schemas.

The only place that names topics and defines schemas: the writer
(:mod:`pipeline.recording.writer`) and the reader (:mod:`pipeline.recording.reader`) use the
:data:`TOPICS` table below. The topics, their encodings and why, the times and crash safety:
docs/design.md §3.
"""

from __future__ import annotations

import importlib.metadata
import json
from dataclasses import dataclass
from typing import Any

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.well_known import MessageEncoding, SchemaEncoding

from rig.interfaces import CameraCalibration

#: Bumped when a payload changes incompatibly; stored in ``/session/meta`` and channel metadata.
#: 2: one ``/board/samples`` message per sample (1 batched them; still read).
SCHEMA_VERSION = 2
#: Foxglove ``frame_id`` of the colour camera.
CAMERA_FRAME_ID = "camera_color"

TOPIC_COLOR = "/camera/color"
TOPIC_COLOR_META = "/camera/color/meta"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_BOARD = "/board/samples"
TOPIC_MOTOR_STATE = "/motors/state"
TOPIC_MOTOR_COMMAND = "/motors/command"
TOPIC_STAGE = "/stage/state"
TOPIC_EVENTS = "/events"
TOPIC_SESSION = "/session/meta"
TOPIC_PHASE = "/protocol/phase"
TOPIC_TRUTH = "/sim/truth"

#: Column order of the board table (the reader's DataFrame, the batched message's arrays).
BOARD_FIELDS = (
    "seq",
    "device_time_us",
    "host_time_ns",
    "photodiode_counts",
    "force_x_n",
    "force_z_n",
    "tendon_force_n",
)
EVENT_LEVELS = ("debug", "info", "warning", "error")


class RecordingError(ValueError):
    """A recording is missing, unreadable, or lacks what was asked; the message names the file
    and, where it applies, the topic and field."""


@dataclass(frozen=True)
class TopicSpec:
    """How one topic is stored: its schema record and message encoding."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str


def _descriptor_set(message_class: Any) -> bytes:
    """Serialized ``FileDescriptorSet`` of a generated class and all its imports (dependencies
    first), the schema data Foxglove expects for ``protobuf`` channels."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor: Any) -> None:
        for dep in file_descriptor.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        file_descriptor.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


_INT = {"type": "integer"}
_NUM = {"type": "number"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


def _json_spec(topic: str, name: str, properties: dict[str, Any], **extra: Any) -> TopicSpec:
    schema = {"title": name, "type": "object", "properties": properties, **extra}
    data = json.dumps(schema, sort_keys=True).encode()
    return TopicSpec(topic, name, SchemaEncoding.JSONSchema, data, MessageEncoding.JSON)


def _pb_spec(topic: str, message_class: Any) -> TopicSpec:
    return TopicSpec(
        topic,
        message_class.DESCRIPTOR.full_name,
        SchemaEncoding.Protobuf,
        _descriptor_set(message_class),
        MessageEncoding.Protobuf,
    )


#: The tendon load cell is optional: null where the board has none.
_BOARD_TYPES = (_INT, _INT, _INT, _INT, _NUM, _NUM, {"type": ["number", "null"]})

#: Every topic of a recording, by name.
TOPICS: dict[str, TopicSpec] = {
    s.topic: s
    for s in (
        _pb_spec(TOPIC_COLOR, PbCompressedImage),
        _json_spec(
            TOPIC_COLOR_META,
            "fibercal.FrameMeta",
            {"index": _INT, "device_time_us": _INT, "host_time_ns": _INT}
            | {"width": _INT, "height": _INT, "encoding": _STR},
        ),
        _pb_spec(TOPIC_CALIBRATION, PbCalibration),
        _json_spec(
            TOPIC_BOARD,
            "fibercal.BoardSample",
            dict(zip(BOARD_FIELDS, _BOARD_TYPES, strict=True)),
            required=list(BOARD_FIELDS[:-1]),
        ),
        _json_spec(
            TOPIC_MOTOR_STATE,
            "fibercal.MotorState",
            {"device_time_ms": _INT, "host_time_ns": _INT, "flexor_ticks": _INT}
            | {"extensor_ticks": _INT, "flexor_load": _INT, "extensor_load": _INT},
        ),
        _json_spec(
            TOPIC_MOTOR_COMMAND,
            "fibercal.MotorCommand",
            {"host_time_ns": _INT, "flexor_ticks": _INT, "extensor_ticks": _INT, "clamped": _BOOL},
        ),
        _json_spec(
            TOPIC_STAGE,
            "fibercal.StageState",
            {"device_time_ms": _INT, "host_time_ns": _INT, "position_mm": _NUM}
            | {"target_mm": _NUM, "surface": _STR},
        ),
        _json_spec(
            TOPIC_EVENTS,
            "fibercal.Event",
            {"host_time_ns": _INT, "level": {"enum": list(EVENT_LEVELS)}, "text": _STR}
            | {"code": _STR, "data": {"type": "object"}},
        ),
        _json_spec(
            TOPIC_SESSION,
            "fibercal.SessionMeta",
            {"session": _STR, "rig_name": _STR, "rig_kind": _STR, "protocol": _STR}
            | {"software_version": _STR, "schema_version": _INT, "start_wall_time_ns": _INT}
            | {"start_wall_time_iso": _STR, "host_time_ns": _INT, "config_json": _STR}
            | {"i0_counts": {"type": ["number", "null"]}, "extra": {"type": "object"}},
        ),
        _json_spec(
            TOPIC_PHASE,
            "fibercal.ProtocolPhase",
            {"host_time_ns": _INT, "index": _INT, "kind": _STR, "name": _STR}
            | {"target": {"type": "object"}},
        ),
        _json_spec(
            TOPIC_TRUTH,
            "fibercal.SimTruth",
            {},
            description="Twin ground truth, column arrays (t_ns, theta_*_deg, force_n, ...);"
            " never an input to training.",
            additionalProperties=_array({}),
        ),
    )
}


#: ``/board/samples`` as schema version 1 wrote it: column arrays, one message per capture tick.
#: Readers still read it; ``RecordingWriter(board_layout="batch")`` writes it (for comparison).
BOARD_BATCH_SPEC = _json_spec(
    TOPIC_BOARD,
    "fibercal.BoardSamples",
    {k: _array(t) for k, t in zip(BOARD_FIELDS, _BOARD_TYPES, strict=True)},
)


def software_version() -> str:
    """Installed fibercal version, or ``pipeline.__version__``, or ``"unknown"``."""
    try:
        return importlib.metadata.version("fibercal")
    except importlib.metadata.PackageNotFoundError:
        import pipeline

        return str(getattr(pipeline, "__version__", "unknown"))


def encode_json(payload: dict[str, Any]) -> bytes:
    """Compact JSON bytes of a message payload."""
    return json.dumps(payload, separators=(",", ":")).encode()


def encode_board_sample(sample: Any) -> bytes:
    """One ``fibercal.BoardSample`` message of a :class:`~rig.interfaces.BoardSample`."""
    return encode_json({k: getattr(sample, k) for k in BOARD_FIELDS})


def _timestamp(msg: Any, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(t_ns), 1_000_000_000)


def encode_image(host_time_ns: int, jpeg: bytes) -> bytes:
    """``foxglove.CompressedImage`` carrying ``jpeg`` unchanged, stamped with the host time."""
    msg = PbCompressedImage(frame_id=CAMERA_FRAME_ID, data=jpeg, format="jpeg")
    _timestamp(msg, host_time_ns)
    return msg.SerializeToString()


def decode_image(data: bytes) -> bytes:
    """JPEG bytes of a ``foxglove.CompressedImage`` message."""
    msg = PbCompressedImage()
    msg.ParseFromString(data)
    return msg.data


def encode_calibration(host_time_ns: int, cal: CameraCalibration) -> bytes:
    """``foxglove.CameraCalibration`` of the pinhole model (R identity, P = [K | 0])."""
    k = [float(v) for v in cal.K]
    if len(k) != 9:
        raise ValueError(f"{TOPIC_CALIBRATION}: K must have 9 values, got {len(k)}")
    p = [k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0]
    msg = PbCalibration(
        frame_id=CAMERA_FRAME_ID,
        width=int(cal.width),
        height=int(cal.height),
        distortion_model=cal.distortion_model,
        D=[float(v) for v in cal.D],
        K=k,
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=p,
    )
    _timestamp(msg, host_time_ns)
    return msg.SerializeToString()


def decode_calibration(data: bytes) -> CameraCalibration:
    """The :class:`~rig.interfaces.CameraCalibration` of a ``foxglove.CameraCalibration``."""
    msg = PbCalibration()
    msg.ParseFromString(data)
    return CameraCalibration(
        width=msg.width,
        height=msg.height,
        K=tuple(msg.K),
        D=tuple(msg.D),
        distortion_model=msg.distortion_model,
    )
