"""The live view: a real foxglove-sdk server, a real Foxglove-protocol client, real captures.

A short twin capture with small frames runs in real time while a WebSocket client speaking the
Foxglove protocol is subscribed to every channel; its channels, schemas, rates and payloads are
checked against the recording the same capture wrote. Bad input (a port in use, a client that
comes and goes, one that never reads) must not cost the recording a message. Rates are counted
on the session's own clock (log times), never timed.
"""

from __future__ import annotations

import base64
import json
import logging
import socket
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

import pipeline.live as live
from pipeline import capture, control
from pipeline.config import ConfigError, LiveConfig, compose, validate_config
from pipeline.live import LiveView
from pipeline.live import topics as lt
from pipeline.live.layout import LAYOUT_PATH, layout_json
from pipeline.live.routine import show_estimates, show_fit, show_labels
from pipeline.recording import RecordingWriter, read_recording
from pipeline.recording import records as rec
from rig.estimator import Estimate
from rig.interfaces import (
    LIVE_STREAMS,
    BoardSample,
    LiveSink,
    MotorCommand,
    MotorState,
    StageState,
)
from tests.helpers.foxglove_client import Client, FlappingClient, SlowClient
from tests.helpers.settings import SHORT_LIVE as SHORT

#: 640x360 frames: the same bench layout at half the pixels.
SMALL = [
    "rig.camera.width=640",
    "rig.camera.height=360",
    "rig.camera.fx=302.5",
    "rig.camera.fy=302.5",
    "rig.camera.cx=320",
    "rig.camera.cy=180",
    "rig.twin.camera.base_px=[210,125]",
    "markers.min_area_px=4",
]
LIVE = ["live.enabled=true", "live.port=0", "live.wait_for_client_s=20", "capture.progress=false"]


def _record_starts(mp: pytest.MonkeyPatch) -> list[LiveView]:
    """Every LiveView started while ``mp`` holds, as it starts (to learn the port it took)."""
    views: list[LiveView] = []
    start = LiveView.start

    def spy(self: LiveView) -> LiveView:
        out = start(self)
        views.append(self)
        return out

    mp.setattr(LiveView, "start", spy)
    return views


@pytest.fixture
def started(monkeypatch: pytest.MonkeyPatch) -> list[LiveView]:
    """Every LiveView started in the test, as it starts."""
    return _record_starts(monkeypatch)


def _client_when_started(views: list[LiveView], cls=Client, **kw):
    """Start ``cls`` on the view's port as soon as a view has started (in a side thread)."""
    import threading

    holder: dict = {}

    def go() -> None:
        while not views:
            threading.Event().wait(0.01)
        holder["client"] = cls(views[0].port, **kw)
        holder["client"].start()

    threading.Thread(target=go, daemon=True).start()
    return holder


@pytest.fixture(scope="module")
def models(short_sweep_models: Path) -> Path:
    """A small total-angle model exported from a short twin session (shared; read only)."""
    return short_sweep_models


@pytest.fixture(scope="module")
def live_capture(models: Path, tmp_path_factory: pytest.TempPathFactory):
    """One real-time twin capture watched by a client subscribed to every channel."""
    mp = pytest.MonkeyPatch()
    views = _record_starts(mp)
    tmp = tmp_path_factory.mktemp("live-capture")
    paths = [f"paths.raw={tmp}", f"paths.models={models}", "session=live"]
    cfg = compose([*paths, "capture.realtime=true", *SHORT, *SMALL, *LIVE])
    holder = _client_when_started(views)
    try:
        summary = capture.run(cfg)
    finally:
        mp.undo()
    got = holder["client"].stop()
    assert holder["client"].error is None, holder["client"].error
    return summary, read_recording(summary["path"]), got, validate_config(cfg), views[0]


def test_the_client_sees_every_channel_with_the_recordings_schemas(live_capture) -> None:
    summary, _, got, _, view = live_capture
    assert summary["complete"] and summary["live_port"] == view.port
    assert got.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    assert got.server_info["name"] == "fibercal capture live"
    assert set(got.channels) == set(lt.ALL_TOPICS)
    for topic, spec in lt.ALL_TOPICS.items():
        ch = got.channels[topic]
        assert (ch["encoding"], ch["schemaName"]) == (spec.message_encoding, spec.schema_name)
        assert ch["schemaEncoding"] == spec.schema_encoding
        if spec.schema_encoding == "protobuf":  # binary schemas travel base64-encoded
            assert base64.b64decode(ch["schema"]) == spec.schema_data
        else:
            assert json.loads(ch["schema"]) == json.loads(spec.schema_data)
    # The recording's topics carry its own schemas: the same table serves both.
    for topic in rec.TOPICS:
        assert lt.ALL_TOPICS[topic] is rec.TOPICS[topic]


def test_message_rates_follow_the_devices(live_capture) -> None:
    _, _, got, cfg, view = live_capture
    board, motor, cam = cfg.rig.board.rate_hz, cfg.rig.motor.rate_hz, cfg.rig.camera.fps
    assert got.rate_hz(rec.TOPIC_BOARD) == pytest.approx(board, rel=0.1)
    assert got.rate_hz(lt.TOPIC_TRUTH) == pytest.approx(board, rel=0.1)
    for topic in (rec.TOPIC_MOTOR_STATE, rec.TOPIC_MOTOR_COMMAND, rec.TOPIC_STAGE):
        assert got.rate_hz(topic) == pytest.approx(motor, rel=0.05)
    assert got.rate_hz(rec.TOPIC_COLOR) == pytest.approx(cam, rel=0.1)
    # Estimates once the rest is over, one per motor state, at its log time (not a rate over
    # the estimates' span: a loop that catches up after a late tick bunches a few states, and
    # over the few seconds after the rest that moves the rate by more than the devices' own).
    est_t = [t for t, _ in got.messages[lt.TOPIC_ESTIMATES]]
    motor_t = [t for t, _ in got.messages[rec.TOPIC_MOTOR_STATE]]
    assert len(est_t) >= motor  # more than a second of them
    assert est_t == [t for t in motor_t if t >= est_t[0]]
    # Annotated frames: some, never above live.image_hz (in the session's clock, plus one).
    n_ann = len(got.messages[lt.TOPIC_ANNOTATED])
    span_s = np.ptp([t for t, _ in got.messages[rec.TOPIC_COLOR]]) * 1e-9
    assert 3 <= n_ann <= cfg.live.image_hz * span_s + 1
    assert len(got.messages[lt.TOPIC_LABELS]) == n_ann
    assert view.stats["dropped"] == 0 and view.stats["errors"] == 0


def test_live_messages_are_the_recorded_ones(live_capture) -> None:
    _, recording, got, _, _ = live_capture
    # Every board sample and motor state, byte for byte as recorded.
    live_board = [m for _, m in got.json(rec.TOPIC_BOARD)]
    assert [m["seq"] for m in live_board] == recording.board["seq"].tolist()
    assert live_board[5] == {k: _plain(recording.board[k].iat[5]) for k in rec.BOARD_FIELDS}
    states = [m["flexor_ticks"] for _, m in got.json(rec.TOPIC_MOTOR_STATE)]
    assert states == recording.motor_state["flexor_ticks"].tolist()
    times = [t for t, _ in got.messages[rec.TOPIC_MOTOR_STATE]]
    assert times == recording.motor_state["host_time_ns"].tolist()
    frames = got.messages[rec.TOPIC_COLOR]
    assert len(frames) == len(recording.frames)
    assert rec.decode_image(frames[3][1]) == list(recording.iter_frames())[3].jpeg
    codes = [m["code"] for _, m in got.json(rec.TOPIC_EVENTS)]
    assert "i0" in codes and codes[-1] == "capture_end"


def test_annotated_frames_labels_and_estimates_decode(live_capture) -> None:
    _, recording, got, cfg, _ = live_capture
    t, data = got.messages[lt.TOPIC_ANNOTATED][0]
    jpeg = rec.decode_image(data)
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    scale = cfg.markers.decode_scale
    assert image.shape == (cfg.rig.camera.height // scale, cfg.rig.camera.width // scale, 3)
    assert t in set(recording.frames["host_time_ns"])  # stamped with its frame's time
    labels = [m for _, m in got.json(lt.TOPIC_LABELS)]
    assert sum(m["label_ok"] for m in labels) >= 0.5 * len(labels)
    ok = [m for m in labels if m["label_ok"]]
    assert all(-5 < m["theta_total_deg"] < 130 for m in ok)
    estimates = [m["theta_total_deg"] for _, m in got.json(lt.TOPIC_ESTIMATES)]
    valid = [e for e in estimates if e["valid"]]
    assert len(valid) >= 0.5 * len(estimates)
    for e in valid:
        half = lt.Z95 * e["std"]
        assert e["lo"] == pytest.approx(e["value"] - half) and e["hi"] == pytest.approx(
            e["value"] + half
        )
    # The estimate follows the finger (its accuracy is the small test model's business).
    truth = {t: m["theta_total_deg"] for t, m in got.json(lt.TOPIC_TRUTH)}
    t_truth = np.array(sorted(truth))
    v_truth = np.array([truth[t] for t in t_truth])
    pairs = [
        (e["theta_total_deg"]["value"], np.interp(t, t_truth, v_truth))
        for t, e in got.json(lt.TOPIC_ESTIMATES)
        if e["theta_total_deg"]["valid"]
    ]
    assert np.corrcoef(np.array(pairs).T)[0, 1] > 0.95
    status = [m for _, m in got.json(lt.TOPIC_STATUS)]
    assert status and status[-1]["clients"] == 1


def test_bad_clients_and_a_port_in_use_cost_the_recording_nothing(
    tmp_path: Path, started: list[LiveView], caplog: pytest.LogCaptureFixture
) -> None:
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    # Full-size frames (~15 MB of them, more than the sockets' buffers hold) and a small
    # backlog: the slow client's outbox fills for sure.
    paths = [f"paths.raw={tmp_path}", "session=bad", f"paths.models={tmp_path / 'none'}"]
    live_opts = [*LIVE[:1], f"live.port={port}", *LIVE[2:], "live.client_backlog=16"]
    cfg = compose([*paths, *SHORT, *live_opts])
    holder = _client_when_started(started, SlowClient)
    flapper = _client_when_started(started, FlappingClient)
    caplog.set_level(logging.INFO)
    try:
        summary = capture.run(cfg)
    finally:
        taken.close()
    cycles = flapper["client"].stop()
    holder["client"].stop()
    view = started[0]
    assert view.port != port and summary["live_port"] == view.port
    warning = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    in_use = f"port {port} on 127.0.0.1 is in use"
    assert any(in_use in w and f"serving on port {view.port} instead" in w for w in warning)
    assert any("does not keep up: the server drops its oldest messages" in w for w in warning)
    assert view.stats["slow_clients"] == 1
    assert cycles >= 3
    # The capture went on and recorded everything.
    assert summary["complete"] and summary["stopped_by"] == "completed"
    r = read_recording(summary["path"])
    assert not r.recovered and r.truncation is None
    assert len(r.board) == summary["board_samples"] and len(r.frames) == summary["frames"]
    assert r.board["seq"].diff().dropna().eq(1).all()
    # The log says who came and went, and how the view ended.
    infos = [r.getMessage() for r in caplog.records]
    assert sum("subscribed" in m for m in infos) >= cycles
    assert sum("left (no subscription remains)" in m for m in infos) >= cycles - 1
    assert any(m.startswith("live view closed:") for m in infos)


def test_a_controller_shows_its_loop_live(tmp_path: Path, models: Path, started) -> None:
    model = next((models / "theta_total_deg").glob("v*"))
    cfg = compose(
        [
            f"paths.reports={tmp_path}",
            "controller=posture",
            f"controller.params.model={model}",
            "controller.params.setpoints_deg=[20.0,40.0]",
            "controller.params.hold_s=1.0",
            "controller.params.settle_s=0.5",
            *LIVE,
        ]
    )
    holder = _client_when_started(started)
    summary = control.run(cfg)
    got = holder["client"].stop()
    assert isinstance(started[0], LiveSink)
    motor = validate_config(cfg).rig.motor.rate_hz
    assert got.rate_hz(lt.TOPIC_ESTIMATES) == pytest.approx(motor, rel=0.05)
    assert got.rate_hz(rec.TOPIC_MOTOR_COMMAND) == pytest.approx(motor, rel=0.05)
    assert got.rate_hz(rec.TOPIC_BOARD) > 150
    est = [m["theta_total_deg"] for _, m in got.json(lt.TOPIC_ESTIMATES)]
    assert len(est) >= 0.9 * summary["n_samples"]
    codes = [m["code"] for _, m in got.json(rec.TOPIC_EVENTS)]
    assert codes[0] == "i0" and codes[-1] == "stop"
    if summary["stopped_reason"] and "watchdog" in summary["stopped_reason"]:
        assert "watchdog" in codes
    assert got.messages[lt.TOPIC_TRUTH]


def test_rig_records_encode_as_the_writer_writes_them(tmp_path: Path) -> None:
    class Tap:
        def __init__(self) -> None:
            self.seen: list[tuple[str, bytes, int]] = []

        def publish(self, topic: str, data: bytes, t_ns: int) -> None:
            self.seen.append((topic, data, t_ns))

    tap = Tap()
    state, cmd = MotorState(3, 10, 40, -12, 7, -2), MotorCommand(11, 41, -13, True)
    sample, stage = BoardSample(5, 99, 12, 640, 0.1, -0.2, None), StageState(4, 13, 0.5, 1.0)
    with RecordingWriter(tmp_path / "s.mcap", session="s", tap=tap) as w:
        w.write_motor_state(state)
        w.write_motor_command(cmd)
        w.write_board([sample])
        w.write_stage(stage)
        w.write_event(14, "warning", "travel clamped", code="clamp", data={"a": 1})
    event = {"level": "warning", "text": "travel clamped", "code": "clamp", "data": {"a": 1}}
    ours = [
        lt.stream_payload("motor_state", state, 10),
        lt.stream_payload("motor_command", cmd, 11),
        lt.stream_payload("board", sample, 12),
        lt.stream_payload("stage", stage, 13),
        lt.stream_payload("event", event, 14),
    ]
    assert ours == [(topic, data) for topic, data, _ in tap.seen]
    assert set(LIVE_STREAMS) == set(lt.STREAM_TOPICS)
    with pytest.raises(KeyError):
        lt.stream_payload("video", b"", 0)


def test_a_full_queue_drops_its_oldest_and_counts_them() -> None:
    view = LiveView(LiveConfig(enabled=True, port=0, queue_size=16))
    for k in range(100):  # before the publisher runs: only the newest 16 can stay
        view.log("board", BoardSample(k, k, k, 600, 0.0, 0.0), k)
    view.start()
    stats = view.close()
    assert stats["dropped"] == 84 and stats["published"] == 16 and stats["queued"] == 100


def test_a_failing_annotator_is_reported_and_the_view_goes_on(caplog) -> None:
    class Broken:
        def annotate(self, jpeg: bytes):
            raise ValueError("no markers today")

    view = LiveView(LiveConfig(enabled=True, port=0), annotator=Broken()).start()
    client = Client(view.port)
    client.start()
    view.wait_for_client(10.0)
    with caplog.at_level(logging.WARNING):
        for k in range(3):
            view.publish(rec.TOPIC_COLOR, rec.encode_image(k, b"\xff\xd8 not a jpeg"), k)
        view.log("board", BoardSample(1, 1, 5, 600, 0.0, 0.0), 5)
        stats = view.close()
    got = client.stop()
    assert stats["errors"] >= 1 and len(got.messages[rec.TOPIC_COLOR]) == 3
    assert len(got.messages[rec.TOPIC_BOARD]) == 1
    assert any("not annotated: no markers today" in r.getMessage() for r in caplog.records)


def test_calibrate_shows_its_adapted_estimates_labels_and_fit() -> None:
    rows = pd.DataFrame(
        {"t_s": [1.0, 1.1, 1.2], "theta_total_deg": [10.0, 12.0, np.nan]}
        | {"label_ok": [True, True, False]}
    )
    estimate = Estimate(
        np.array([10.5, 12.5, 99.0]),
        np.array([0.5, 0.5, np.inf]),
        np.array([True, True, False]),
        np.array(["", "", "input outside the training range"]),
    )
    view = LiveView(LiveConfig(enabled=True, port=0)).start()
    client = Client(view.port)
    client.start()
    assert view.wait_for_client(10.0)
    show_estimates(view, "theta_total_deg", estimate, rows)
    show_fit(view, "theta_total_deg", {"shift_at_knots": [0.4, -0.2]}, rows)
    show_labels(view, rows)
    view.close()
    got = client.stop()
    est = got.json(lt.TOPIC_ESTIMATES)
    assert [t for t, _ in est] == [1_000_000_000, 1_100_000_000, 1_200_000_000]
    first, last = est[0][1]["theta_total_deg"], est[-1][1]["theta_total_deg"]
    assert first["lo"] == pytest.approx(10.5 - lt.Z95 * 0.5) and first["valid"]
    assert last["std"] is None and last["hi"] is None and not last["valid"]
    labels = [m for _, m in got.json(lt.TOPIC_LABELS)]
    assert [m["theta_total_deg"] for m in labels] == [10.0, 12.0, None]
    assert [m["label_ok"] for m in labels] == [True, True, False]
    (event,) = [m for _, m in got.json(rec.TOPIC_EVENTS)]
    assert event["code"] == "calibration" and event["data"]["shift_at_knots"] == [0.4, -0.2]


def test_live_config_is_typed_and_off_by_default(caplog: pytest.LogCaptureFixture) -> None:
    composed = compose([])
    cfg = validate_config(composed)
    assert cfg.live.enabled is False and cfg.live.port == 8765
    for key, value, error in (
        ("port", 70000, r"^live\.port: must be <= 65535, got 70000"),
        ("image_hz", 0.0, r"^live\.image_hz: must be > 0"),
        ("host", " ", r"^live\.host: must name an interface"),
    ):
        bad = composed.copy()
        bad.live[key] = value
        with pytest.raises(ConfigError, match=error):
            validate_config(bad)
    with live.live_view(cfg) as view:
        assert view is None
    # A server that cannot start: a warning, and the run goes on without the view.
    unusable = composed.copy()
    unusable.live.enabled, unusable.live.host = True, "256.0.0.1"
    with caplog.at_level(logging.WARNING), live.live_view(validate_config(unusable)) as view:
        assert view is None
    assert any("live view off: the server did not start on 256.0.0.1:8765" in r.getMessage()
               for r in caplog.records)  # fmt: skip


def _topic_of(path: str) -> str:
    """``/live/estimates.theta_total_deg.value`` -> ``/live/estimates``."""
    return path.split(".", 1)[0].split("{", 1)[0].split("[", 1)[0]


def _paths(node) -> list[str]:
    keys = ("value", "imageTopic", "calibrationTopic", "topicPath")
    if isinstance(node, dict):
        found = [v for k, v in node.items() if k in keys and isinstance(v, str)]
        return found + [p for v in node.values() for p in _paths(v)]
    if isinstance(node, list):
        return [p for v in node for p in _paths(v)]
    return []


def test_the_shipped_layout_names_only_served_topics_and_fields() -> None:
    text = LAYOUT_PATH.read_text()
    layout = json.loads(text)
    assert text == layout_json()  # python -m pipeline.live.layout wrote it
    paths = _paths(layout)
    topics = {_topic_of(p) for p in paths}
    assert topics <= set(lt.ALL_TOPICS)
    assert {lt.TOPIC_ANNOTATED, rec.TOPIC_BOARD, rec.TOPIC_MOTOR_STATE, rec.TOPIC_EVENTS} <= topics
    assert {lt.TOPIC_ESTIMATES, lt.TOPIC_LABELS, lt.TOPIC_TRUTH} <= topics
    for p in paths:
        spec = lt.ALL_TOPICS[_topic_of(p)]
        if "." in p and spec.schema_encoding == "jsonschema":
            field, *rest = p.split(".", 1)[1].split(".")
            props = json.loads(spec.schema_data)["properties"]
            assert field in props, p
            if rest:
                assert rest[0] in props[field]["properties"], p


def _plain(value):
    if isinstance(value, float) and np.isnan(value):
        return None
    return value.item() if hasattr(value, "item") else value
