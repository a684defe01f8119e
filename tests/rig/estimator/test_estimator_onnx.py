"""A session-calibrated version's ``model.onnx`` is its calibrated estimate: onnxruntime gives
what :class:`rig.estimator.LiveEstimator` gives, and where ONNX cannot express a part, the
export and the card say so."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.export.onnx import OnnxUnsupported, build_estimate_onnx, write_calibrated_onnx
from rig.estimator import LiveEstimator
from rig.estimator.mlp import load_params
from tests.helpers.shipped_models import SESSION, TARGETS

ort = pytest.importorskip("onnxruntime")


def _run(path: Path, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    mean, std = sess.run(["mean", "std"], {"x": x})
    return mean, std


@pytest.mark.parametrize("target", TARGETS)
def test_onnxruntime_gives_the_calibrated_estimate(
    shipped_models: Path, twin_processed: Path, target: str
) -> None:
    folder = shipped_models / "models" / target / f"v1-{SESSION}-camera"
    est = LiveEstimator.load(folder)
    rows = pd.concat([pd.read_parquet(f) for f in sorted(twin_processed.glob("*.parquet"))])
    rows = rows.iloc[::5]
    x = np.stack([rows[n].to_numpy(np.float64) for n in est.reads], axis=1)
    e = est.estimate(**{n: x[:, i] for i, n in enumerate(est.reads)})
    mean, std = _run(folder / "model.onnx", x)
    ok = np.asarray(e.valid)
    assert ok.mean() > 0.5  # mostly inside the ranges: a real comparison
    np.testing.assert_allclose(mean[ok], e.value[ok], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(std[ok], e.std[ok], rtol=1e-6, atol=1e-6)
    # The graph says what it is, and the card says so; the base version's is the network's.
    assert "calibrated estimate" in (folder / "card.md").read_text()
    base_mean, _ = _run(folder.parent / "v1" / "model.onnx", x[:, : len(est.inputs)])
    if est.prior is not None or est.calibration is not None:
        assert not np.allclose(base_mean[ok], mean[ok], atol=1e-3)


def test_a_part_onnx_cannot_express_is_said_in_one_line_and_on_the_card(
    shipped_models: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A session fit of one knot (a constant shift): the graph's hats need two."""
    folder = tmp_path / "force_n" / ".tmp-x"
    folder.mkdir(parents=True)
    src = shipped_models / "models" / "force_n" / "v1"
    for f in ("weights.npz", "model.json", "model.onnx"):
        (folder / f).write_bytes((src / f).read_bytes())
    fit = {"knots": [1.0], "weights": [0.2, 0.0], "cov": [[0.01, 0.0], [0.0, 0.01]],
           "residual_sd": 0.1, "labels": "camera", "n_rows": 10, "n_bins": 2}  # fmt: skip
    meta = json.loads((folder / "model.json").read_text())
    with pytest.raises(OnnxUnsupported, match="two knots"):
        build_estimate_onnx(load_params(folder / "weights.npz"), meta, fit)
    before = (folder / "model.onnx").read_bytes()
    with caplog.at_level(logging.WARNING):
        note = write_calibrated_onnx(folder, fit)
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(lines) == 1 and "\n" not in lines[0] and "two knots" in lines[0]
    assert "base network's alone" in note and "two knots" in note
    assert (folder / "model.onnx").read_bytes() == before
