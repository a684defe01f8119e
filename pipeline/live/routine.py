"""The calibrate stage in the live view: the routine's rows, estimated by the adapted models.

Calibrate reads a recorded routine rather than a running rig, so it shows its result: for each
row of the routine (its time on the session's clock, ``t_s``), the session-calibrated estimate of
every target with its 95 % band on ``/live/estimates``, the camera's labels on ``/live/labels``,
and one ``/events`` message per target with the fit. Start Foxglove first (or set
``live.wait_for_client_s``): the rows go out as soon as the fit is done.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from pipeline.live import topics as lt
from pipeline.recording import records as rec


def _t_ns(rows: pd.DataFrame) -> np.ndarray:
    return np.round(rows["t_s"].to_numpy(np.float64) * 1e9).astype(np.int64)


def show_estimates(view: Any, target: str, estimate: Any, rows: pd.DataFrame) -> None:
    """``estimate`` (arrays over ``rows``) of ``target`` on ``/live/estimates``."""
    value, std = np.asarray(estimate.value, float), np.asarray(estimate.std, float)
    valid, reason = np.asarray(estimate.valid, bool), np.asarray(estimate.reason, str)
    for i, t in enumerate(_t_ns(rows)):
        view.log("estimates", {target: (value[i], std[i], valid[i], reason[i])}, int(t))


def show_labels(view: Any, rows: pd.DataFrame) -> None:
    """The routine's camera labels on ``/live/labels``, one message per row (frame)."""
    cols = [c for c in lt.ANGLES if c in rows]
    ok = rows["label_ok"].astype(bool).to_numpy() if "label_ok" in rows else np.ones(len(rows))
    frames = rows["frame"].to_numpy() if "frame" in rows else np.arange(len(rows))
    for i, t in enumerate(_t_ns(rows)):
        labels = {"host_time_ns": int(t), "frame": int(frames[i])}
        labels |= {c: lt.finite(rows[c].iat[i]) for c in cols}
        labels |= {"label_ok": bool(ok[i]), "flags": []}
        view.publish(lt.TOPIC_LABELS, rec.encode_json(labels), int(t))


def show_fit(view: Any, target: str, figures: dict[str, Any], rows: pd.DataFrame) -> None:
    """One ``/events`` message with a target's fit, at the routine's end."""
    t = int(_t_ns(rows)[-1]) if len(rows) else 0
    text = f"{target}: calibrated, shift at the knots {figures.get('shift_at_knots')}"
    view.log("event", {"level": "info", "text": text, "code": "calibration", "data": figures}, t)
