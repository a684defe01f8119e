"""Board samples one message each (plottable as they are), and recordings of schema version 1.

``data/recording_v1.mcap`` was written by the schema-version-1 writer (board samples batched
four to a message as column arrays under ``fibercal.BoardSamples``): 16 samples, 4 frames,
4 motor states, an I0 event.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader

from pipeline.recording import RecordingWriter, read_recording
from pipeline.recording import records as rec
from rig.interfaces import BoardSample

V1 = Path(__file__).parent / "data" / "recording_v1.mcap"
MS = 1_000_000


def _samples(n: int) -> list[BoardSample]:
    return [
        BoardSample(k, 5000 * k, 10 * MS + 5 * MS * k, 600 + k, 0.01 * k, -0.02, 0.5 + k / 8)
        for k in range(n)
    ]


def _messages(path: Path, topic: str) -> tuple[str, list[tuple[int, dict]]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        out = [
            (m.log_time, json.loads(m.data))
            for schema, _, m in reader.iter_messages(topics=[topic])
            if schema is not None
        ]
        summary = reader.get_summary()
    assert summary is not None
    (channel,) = [c for c in summary.channels.values() if c.topic == topic]
    return summary.schemas[channel.schema_id].name, out


def test_one_message_per_board_sample_at_its_host_time(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    samples = _samples(12)
    with RecordingWriter(path, session="s") as w:
        w.write_board(samples[:5])
        w.write_board(samples[5:])
    schema, msgs = _messages(path, rec.TOPIC_BOARD)
    assert schema == "fibercal.BoardSample"
    assert [t for t, _ in msgs] == [s.host_time_ns for s in samples]
    # Scalars, not arrays: Foxglove plots /board/samples.photodiode_counts as it is.
    assert [m["photodiode_counts"] for _, m in msgs] == [s.photodiode_counts for s in samples]
    assert all(set(m) == set(rec.BOARD_FIELDS) for _, m in msgs)
    spec = json.loads(rec.TOPICS[rec.TOPIC_BOARD].schema_data)
    assert spec["properties"]["photodiode_counts"] == {"type": "integer"}
    board = read_recording(path).board
    assert list(board.columns) == list(rec.BOARD_FIELDS)
    assert board["seq"].tolist() == list(range(12))
    np.testing.assert_allclose(board["tendon_force_n"], [s.tendon_force_n for s in samples])


def test_batch_layout_reads_into_the_same_table(tmp_path: Path) -> None:
    samples = _samples(9)
    tables = {}
    for layout in ("sample", "batch"):
        path = tmp_path / f"{layout}.mcap"
        with RecordingWriter(path, session="s", board_layout=layout) as w:
            w.write_board(samples[:4])
            w.write_board(samples[4:])
        tables[layout] = read_recording(path).board
    schema, msgs = _messages(tmp_path / "batch.mcap", rec.TOPIC_BOARD)
    assert schema == "fibercal.BoardSamples" and len(msgs) == 2
    pd.testing.assert_frame_equal(tables["sample"], tables["batch"])
    with pytest.raises(ValueError, match="board_layout"):
        RecordingWriter(tmp_path / "x.mcap", session="s", board_layout="rows")


def test_a_schema_version_1_recording_still_reads() -> None:
    r = read_recording(V1)
    assert not r.recovered and r.warnings == []
    assert r.session["schema_version"] == 1 and r.session["session"] == "v1"
    assert list(r.board.columns) == list(rec.BOARD_FIELDS)
    assert r.board["seq"].tolist() == list(range(16))
    assert r.board["photodiode_counts"].tolist() == list(range(600, 616))
    np.testing.assert_allclose(r.board["force_x_n"].iloc[:4], [0.0, 0.01, 0.02, 0.03])
    assert r.board["tendon_force_n"].isna().all()
    assert len(r.frames) == 4 and len(list(r.iter_frames())) == 4
    assert len(r.motor_state) == 4 and r.i0_counts == 606.0
    assert r.truncation is None
    assert r.truth["theta_total_deg"].tolist() == [0.0, 1.0, 2.0, 3.0]
