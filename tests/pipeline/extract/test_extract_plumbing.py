"""The extract stage's one-pass plumbing: the scan yields what two reads gave, and the markers
table does not depend on how many workers detect."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from mcap.records import Chunk
from mcap.stream_reader import StreamReader, breakup_chunk

from pipeline import extract
from pipeline.config import compose
from pipeline.recording import RecordingWriter, read_recording
from pipeline.recording import records as rec
from pipeline.recording.reader import RecordingScan, _chunk_records
from rig.interfaces import ColorFrame
from tests.helpers.recording_child import jpeg_for
from tests.helpers.recordings import write_session
from tests.helpers.twin_session import SESSION, overrides

MS = 1_000_000


def scan(path: Path) -> tuple[list, object]:
    s = RecordingScan(path)
    return list(s), s.recording


def assert_same_recording(a, b) -> None:
    assert a.message_counts == b.message_counts and a.warnings == b.warnings
    assert a.recovered == b.recovered and a.session == b.session
    for topic in a.tables:
        pd.testing.assert_frame_equal(a.tables[topic], b.tables[topic])


def test_scan_equals_read_then_iter_frames_on_whole_cut_and_damaged_files(tmp_path) -> None:
    full = tmp_path / "full.mcap"
    write_session(full, n_frames=30, chunk_size=4096)  # many chunks: cuts land in and between
    data = full.read_bytes()
    damaged = bytearray(data)
    damaged[data.index(jpeg_for(12)[200:240]) + 20] ^= 0xFF  # inside a chunk: its CRC fails
    cases = {"full": data, "damaged": bytes(damaged)}
    cases |= {f"cut{c}": data[:c] for c in range(200, len(data), len(data) // 7)}
    for name, content in cases.items():
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(content)
        frames, recording = scan(path)
        reference = read_recording(path)
        assert frames == list(reference.iter_frames()), name
        assert_same_recording(recording, reference)
    assert any("corrupt chunk" in w for w in read_recording(tmp_path / "damaged.mcap").warnings)


def test_a_frame_whose_meta_is_lost_is_dropped_and_the_rest_keep_their_order(tmp_path) -> None:
    path = tmp_path / "lost.mcap"
    with RecordingWriter(path, session="lost") as w:
        for i in range(6):
            t = (i + 1) * 33 * MS
            if i == 2:  # the image only, as when its meta sat in a chunk that was lost
                w._add(rec.TOPIC_COLOR, t, rec.encode_image(t, jpeg_for(i)))
                continue
            w.write_frame(ColorFrame(i, 1000 * i, t, "jpeg", jpeg_for(i), 160, 120))
    frames, recording = scan(path)
    assert [f.index for f in frames] == [0, 1, 3, 4, 5]
    assert [f.jpeg for f in frames] == [jpeg_for(i) for i in (0, 1, 3, 4, 5)]
    assert frames == list(read_recording(path).iter_frames())
    assert len(recording.frames) == 5


def test_scan_iterates_before_its_recording_exists(tmp_path) -> None:
    path = tmp_path / "s.mcap"
    write_session(path, n_frames=3)
    s = RecordingScan(path)
    with pytest.raises(RuntimeError, match="has not run to its end"):
        s.recording  # noqa: B018
    assert len(list(s)) == 3 and len(s.recording.frames) == 3


def test_chunk_records_match_the_mcap_library(shared_twin_session) -> None:
    path = Path(shared_twin_session["root"]) / "raw" / f"{SESSION}.mcap"
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 1
    for chunk in chunks:
        assert _chunk_records(chunk) == breakup_chunk(chunk, validate_crc=True)


def test_one_worker_and_two_give_the_same_markers_table(shared_twin_session, tmp_path) -> None:
    session = shared_twin_session  # extracted with the default extract.n_jobs (2)
    assert session["extract"]["n_jobs"] == 2
    root = Path(session["root"])
    two = pd.read_parquet(root / "interim" / SESSION / "markers.parquet")
    cfg = compose(
        [
            *overrides(root, f"session={SESSION}", "extract.n_jobs=1"),
            f"paths.interim={tmp_path / 'interim'}",
        ]
    )
    one = extract.run(cfg)["sessions"][SESSION]
    assert one["n_jobs"] == 1 and one["cores"] == 1
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "interim" / SESSION / "markers.parquet"), two
    )
    assert one["truth"] == session["extract"]["truth"]
    # The chunk size, not the workers, fixes where a tracker starts afresh.
    assert len(two) > 2 * cfg.extract.chunk_size


def test_a_scan_decodes_only_the_tables_asked_for(tmp_path) -> None:
    path = tmp_path / "s.mcap"
    write_session(path, n_frames=5)
    s = RecordingScan(path, tables=[rec.TOPIC_TRUTH])
    frames = list(s)
    full = read_recording(path)
    assert frames == list(full.iter_frames())
    assert s.recording.message_counts == full.message_counts  # still counted
    assert s.recording.board.empty and not full.board.empty  # not decoded
    pd.testing.assert_frame_equal(s.recording.truth, full.truth)
    pd.testing.assert_frame_equal(s.recording.frames, full.frames)  # meta: always
