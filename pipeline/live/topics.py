"""The live view's own topics and how rig records become messages of the recording's topics.

The live view publishes every recording topic under the recording's own schema
(:data:`pipeline.recording.TOPICS`), plus :data:`LIVE_TOPICS`, which exist only live (worked
out while the session runs, off the loop's thread). The topics and their payloads: docs/live.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

from pipeline.dataset import TARGETS
from pipeline.recording import records as rec
from rig.config import JOINTS

TOPIC_ANNOTATED = "/live/camera/annotated"
TOPIC_LABELS = "/live/labels"
TOPIC_ESTIMATES = "/live/estimates"
TOPIC_TRUTH = "/live/truth"
TOPIC_STATUS = "/live/status"

#: Two-sided 95 % band of a Gaussian estimate: value +- Z95 * std.
Z95 = 1.959964
ANGLES = (*(f"theta_{j}_deg" for j in JOINTS), "theta_total_deg")
#: Truth fields the live view plots (the twin's full record stays in ``/sim/truth``).
TRUTH_FIELDS = (*ANGLES, "force_n", "flexor_mm", "extensor_mm", "flexor_tension_n")
TRUTH_FIELDS += ("intensity_ratio_true", "contact_depth_mm")

_NUM = {"type": ["number", "null"]}
_INT = {"type": "integer"}
_ESTIMATE = {
    "type": "object",
    "properties": {
        "value": _NUM,
        "std": _NUM,
        "lo": _NUM | {"description": "value - 1.96 std: the 95 % band's lower edge"},
        "hi": _NUM | {"description": "value + 1.96 std: the 95 % band's upper edge"},
        "valid": {"type": "boolean"},
        "reason": {"type": "string"},
    },
}


def _spec(topic: str, name: str, properties: dict[str, Any]) -> rec.TopicSpec:
    schema = {"title": name, "type": "object", "properties": properties}
    data = json.dumps(schema, sort_keys=True).encode()
    return rec.TopicSpec(topic, name, "jsonschema", data, "json")


#: The live-only topics, by name (the recording's come from :data:`pipeline.recording.TOPICS`).
LIVE_TOPICS: dict[str, rec.TopicSpec] = {
    s.topic: s
    for s in (
        dataclasses.replace(rec.TOPICS[rec.TOPIC_COLOR], topic=TOPIC_ANNOTATED),
        _spec(
            TOPIC_LABELS,
            "fibercal.LiveLabels",
            {"host_time_ns": _INT, "frame": _INT, **dict.fromkeys(ANGLES, _NUM)}
            | {"label_ok": {"type": "boolean"}, "flags": {"type": "array"}},
        ),
        _spec(
            TOPIC_ESTIMATES,
            "fibercal.LiveEstimates",
            {"host_time_ns": _INT, **dict.fromkeys(TARGETS, _ESTIMATE)},
        ),
        _spec(
            TOPIC_TRUTH, "fibercal.LiveTruth", {"t_ns": _INT, **dict.fromkeys(TRUTH_FIELDS, _NUM)}
        ),
        _spec(
            TOPIC_STATUS,
            "fibercal.LiveStatus",
            dict.fromkeys(
                ("queued", "published", "dropped", "frames_annotated", "frames_skipped"), _INT
            )
            | {"clients": _INT, "subscriptions": _INT, "errors": _INT, "slow_clients": _INT},
        ),
    )
}

#: Every topic the live view serves: the recording's, then its own.
ALL_TOPICS: dict[str, rec.TopicSpec] = {**rec.TOPICS, **LIVE_TOPICS}

#: Rig loop streams (:data:`rig.interfaces.LIVE_STREAMS`) published on recording topics.
STREAM_TOPICS = {
    "motor_state": rec.TOPIC_MOTOR_STATE,
    "motor_command": rec.TOPIC_MOTOR_COMMAND,
    "board": rec.TOPIC_BOARD,
    "stage": rec.TOPIC_STAGE,
    "event": rec.TOPIC_EVENTS,
    "estimates": TOPIC_ESTIMATES,
    "truth": TOPIC_TRUTH,
}


def finite(value: Any) -> Any:
    """``value`` as a plain JSON number, or ``None`` where it is not a finite number."""
    if isinstance(value, bool) or value is None:
        return value
    try:
        v = float(value)
    except (TypeError, ValueError):
        return value
    if not math.isfinite(v):
        return None
    return int(value) if isinstance(value, int) else v


def estimate_payload(t_ns: int, estimates: dict[str, tuple[Any, Any, Any, Any]]) -> bytes:
    """``/live/estimates`` of ``{target: (value, std, valid, reason)}``."""
    out: dict[str, Any] = {"host_time_ns": int(t_ns)}
    for target, (value, std, valid, reason) in estimates.items():
        v, s = float(value), float(std)
        band = Z95 * s
        out[target] = {
            "value": finite(v),
            "std": finite(s),
            "lo": finite(v - band),
            "hi": finite(v + band),
            "valid": bool(valid),
            "reason": str(reason),
        }
    return rec.encode_json(out)


def truth_payload(record: dict[str, Any]) -> bytes:
    """``/live/truth`` of one twin truth step record."""
    out = {"t_ns": int(record["t_ns"])}
    out |= {k: finite(record[k]) for k in TRUTH_FIELDS if k in record}
    return rec.encode_json(out)


def stream_payload(stream: str, record: Any, t_ns: int) -> tuple[str, bytes]:
    """Topic and message of a rig loop's record: the recording's own encoding where the
    recording has the topic (the same bytes :class:`~pipeline.recording.RecordingWriter`
    writes), the live topic's otherwise.

    Raises
    ------
    KeyError
        For a stream that is not one of :data:`rig.interfaces.LIVE_STREAMS`.
    """
    topic = STREAM_TOPICS[stream]
    if stream == "board":
        return topic, rec.encode_board_sample(record)
    if stream == "event":
        payload = {"host_time_ns": int(t_ns), "level": record["level"], "text": record["text"]}
        payload |= {"code": record.get("code", ""), "data": record.get("data") or {}}
        return topic, rec.encode_json(payload)
    if stream == "estimates":
        return topic, estimate_payload(t_ns, record)
    if stream == "truth":
        return topic, truth_payload(record)
    return topic, rec.encode_json(dataclasses.asdict(record))
