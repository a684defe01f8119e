"""The parsers fuzzed with hypothesis: board lines, MCAP recovery, ``model.json``.

Each fails only in its own documented way: ``LineError``, ``RecordingError``, ``ArtifactError``
(never an ``IndexError``, ``KeyError``, ``TypeError`` or a crash deep in numpy).
"""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import export
from pipeline.config import compose
from pipeline.recording import RecordingError, read_recording
from rig.config import RigConfig, load_rig_config
from rig.estimator.artifact import MODEL_JSON, ArtifactError, load_artifact, write_manifest
from rig.hardware.board import LineError, SerialBoard, format_line, parse_line
from tests.helpers.recordings import write_session
from tests.helpers.run_fixture import make_run

FUZZ = settings(
    max_examples=200,
    derandomize=True,  # the same examples on every run
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@functools.lru_cache(maxsize=1)
def _hardware() -> RigConfig:
    return load_rig_config("hardware")


# -------------------------------------------------------------------------- board lines
@FUZZ
@given(st.binary(max_size=80))
def test_parse_line_raises_only_line_error(line: bytes) -> None:
    try:
        fields = parse_line(line)
    except LineError:
        return
    assert isinstance(fields, list) and all(isinstance(f, str) for f in fields)


@FUZZ
@given(
    st.text(
        st.characters(min_codepoint=32, max_codepoint=126, exclude_characters="$*"),
        min_size=1,
        max_size=60,
    )
)
def test_a_formatted_line_parses_back(payload: str) -> None:
    assert parse_line(format_line(payload).rstrip(b"\r\n")) == payload.split(",")


@FUZZ
@given(
    st.lists(st.one_of(st.binary(max_size=40), st.sampled_from([b"$F,1,2,3,4,5*5B"])), max_size=8)
)
def test_the_board_reader_counts_garbage_and_never_raises(lines: list[bytes]) -> None:
    cfg = _hardware()
    assert cfg.hardware is not None
    board = SerialBoard(cfg.board, cfg.hardware)  # not started: lines are fed as read
    for line in lines:
        board._handle(line, 1)
    stats = board.stats
    assert stats["received"] + stats["corrupt"] <= len(lines)
    assert all(s.seq == 1 for s in board.read())


# -------------------------------------------------------------------------- MCAP recovery
@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, int]:
    """A small real recording (many chunks) and how many messages it holds."""
    path = tmp_path_factory.mktemp("fuzz-mcap") / "s.mcap"
    write_session(path, n_frames=12, chunk_size=2048)
    return path.read_bytes(), read_recording(path).n_messages


@settings(FUZZ, max_examples=100)
@given(
    cut=st.floats(0.0, 1.0),
    flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=4),
)
def test_a_damaged_recording_reads_or_is_refused_by_name(recording, tmp_path, cut, flips) -> None:
    whole, n_messages = recording
    data = bytearray(whole[: max(1, int(cut * len(whole)))])
    for where, mask in flips:
        data[min(int(where * len(data)), len(data) - 1)] ^= mask
    path = tmp_path / "d.mcap"
    path.write_bytes(bytes(data))
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        assert str(path) in str(exc)
        return
    frames = list(rec.iter_frames())  # the frames it lists are readable
    assert len(frames) <= 12 and rec.n_messages <= n_messages


# -------------------------------------------------------------------------- model.json
@pytest.fixture(scope="module")
def artifact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    fx = make_run(tmp_path_factory.mktemp("fuzz-artifact"), epochs=10)
    return Path(export.run(compose(fx.overrides()))["models"][0]["path"])


def _paths(node, prefix=()):
    """Every key path of a JSON tree."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=6,
)


@settings(FUZZ, max_examples=100)
@given(data=st.data())
def test_any_edit_of_model_json_loads_or_is_refused_by_name(artifact, tmp_path, data) -> None:
    meta = json.loads((artifact / MODEL_JSON).read_text())
    paths = sorted(_paths(meta), key=repr)
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        parent = meta
        try:
            for key in path[:-1]:
                parent = parent[key]
            if data.draw(st.booleans()) and isinstance(parent, dict):
                parent.pop(path[-1], None)
            else:
                parent[path[-1]] = data.draw(_JSON)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed or replaced this path
    folder = tmp_path / "theta_total_deg" / "v1"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(artifact, folder)
    (folder / MODEL_JSON).write_text(json.dumps(meta))
    write_manifest(folder)  # re-sealed: only the content checks stand between it and the rig
    try:
        load_artifact(folder)
    except ArtifactError as exc:
        assert "model.json" in str(exc) or "weights.npz" in str(exc) or str(folder) in str(exc)
