"""Stick, pre-slip and slip from the tactile pad's intensity alone (thesis ch. I 3, Figs. 6-7).

:class:`PhaseClassifier` labels each board sample in real time; :class:`DerivativeBaseline` is
the named baseline (slip while ``|dI/dt|`` passes a threshold); :func:`score_phases` gives
per-phase precision and recall, detection latency and false alarms per minute against the
records of the twin's loading-machine test (:mod:`rig.grasp_model`'s ``StickSlipRecord``).
See docs/controllers.md, "Stick / pre-slip / slip".
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from rig.config import PhaseClassifierConfig, TactileConfig
from rig.grasp_model import PHASES, PRE_SLIP, SLIP, STICK, StickSlipRecord


class _Slope:
    """Least-squares slope of the last ``window_s`` of samples, 1/s (causal)."""

    def __init__(self, window_s: float, rate_hz: float) -> None:
        self.n = max(3, round(window_s * rate_hz) + 1)
        self.buf: deque[float] = deque(maxlen=self.n)
        self.period = 1.0 / rate_hz
        k = np.arange(self.n) - (self.n - 1) / 2.0
        self.weights = k / (np.sum(k * k) * self.period)

    def update(self, value: float) -> float | None:
        self.buf.append(value)
        if len(self.buf) < self.n:
            return None
        return float(np.dot(self.weights, np.fromiter(self.buf, float, self.n)))


class PhaseClassifier:
    """Stick / pre-slip / slip of each board sample, from the intensity alone (``update``).

    The stick rate is the steepest fall seen since the last slip, so the rules hold whatever
    the material, indenter, normal force or speed (rig.tactile.classifier):

    - slip: rising faster than ``slip_rise_fraction`` of the stick rate (light restored), until
      the rise falls below ``slip_exit_fraction`` of that;
    - pre-slip: falling, but slower than ``pre_slip_fraction`` of the stick rate;
    - stick: otherwise (steady, or falling near the stick rate).

    Examples
    --------
    >>> from rig.config import default_rig
    >>> clf = PhaseClassifier(default_rig().tactile)
    >>> [PHASES[clf.update(1.0 - 0.3 * k / 200)] for k in range(40)][-1]  # falling steadily
    'stick'
    """

    def __init__(
        self,
        tac: TactileConfig,
        window_s: float | None = None,
        thresholds: PhaseClassifierConfig | None = None,
    ) -> None:
        c = thresholds or tac.classifier
        self.cfg = c
        # A longer window sees slower falls (a grasp's creep) at the cost of latency.
        self.slope = _Slope(window_s or c.slope_window_s, tac.rate_hz)
        scale = (c.slope_window_s / window_s) ** 1.5 if window_s else 1.0
        # The slope's noise falls as window^-1.5: so may the floor.
        self.floor_per_s = c.floor_per_s * min(scale, 1.0)
        self.stick_rate = 0.0  # most negative slope since the last slip, 1/s
        self.phase = STICK

    def update(self, ratio: float) -> int:
        """Take the next board sample; return its phase (``STICK``, ``PRE_SLIP``, ``SLIP``)."""
        c = self.cfg
        s = self.slope.update(ratio)
        if s is None or not math.isfinite(s):
            return self.phase
        floor = self.floor_per_s
        rise = max(floor, c.slip_rise_fraction * abs(self.stick_rate))
        # Hysteresis: a slip lasts until the rise has mostly died away, so noise on the slope
        # does not split one slip into several.
        if s > rise or (self.phase == SLIP and s > c.slip_exit_fraction * rise):
            phase = SLIP
        else:
            if self.phase == SLIP:
                self.stick_rate = 0.0  # a new stick starts after every slip
            self.stick_rate = min(self.stick_rate, s)
            falling = s < -floor
            slow = s > c.pre_slip_fraction * self.stick_rate
            phase = PRE_SLIP if falling and slow and self.stick_rate < -floor else STICK
        self.phase = phase
        return phase


def label_phases(
    ratio: np.ndarray, rate_hz: float, c: PhaseClassifierConfig
) -> tuple[np.ndarray, np.ndarray]:
    """:class:`PhaseClassifier`'s labels over a whole record at once, and its feature.

    The same rules sample by sample (the slope by one convolution, the state in a plain loop:
    fast enough to search thresholds over many records). The feature is the slope over the
    stick rate's magnitude (NaN before the first full window or while no fall was seen): what
    the thresholds cut.
    """
    slope = _Slope(c.slope_window_s, rate_hz)
    n = slope.n
    labels = np.zeros(ratio.size, dtype=int)
    feature = np.full(ratio.size, np.nan)
    if ratio.size < n:
        return labels, feature
    slopes = np.convolve(ratio, slope.weights[::-1], mode="valid").tolist()
    floor = c.floor_per_s
    pre, rise_f, exit_f = c.pre_slip_fraction, c.slip_rise_fraction, c.slip_exit_fraction
    stick_rate = 0.0
    phase = STICK
    out = labels.tolist()
    feat = feature.tolist()
    for i, s in enumerate(slopes, start=n - 1):
        if not math.isfinite(s):
            out[i] = phase
            continue
        rise = max(floor, rise_f * abs(stick_rate))
        if stick_rate < 0.0:
            feat[i] = s / -stick_rate
        if s > rise or (phase == SLIP and s > exit_f * rise):
            phase = SLIP
        else:
            if phase == SLIP:
                stick_rate = 0.0
            stick_rate = min(stick_rate, s)
            falling = s < -floor
            slow = s > pre * stick_rate
            phase = PRE_SLIP if falling and slow and stick_rate < -floor else STICK
        out[i] = phase
    return np.array(out, dtype=int), np.array(feat)


class DerivativeBaseline:
    """The named baseline: slip while ``|dI/dt|`` exceeds a fixed threshold, else stick."""

    def __init__(self, tac: TactileConfig) -> None:
        self.slope = _Slope(tac.classifier.slope_window_s, tac.rate_hz)
        self.threshold = tac.baseline_threshold_per_s

    def update(self, ratio: float) -> int:
        s = self.slope.update(ratio)
        return SLIP if s is not None and abs(s) > self.threshold else STICK


def classify(record: StickSlipRecord, clf: PhaseClassifier | DerivativeBaseline) -> np.ndarray:
    """Run a classifier over a record's samples, in order (as it would run live)."""
    return np.array([clf.update(float(r)) for r in record.ratio], dtype=int)


def _onsets(labels: np.ndarray, phase: int) -> np.ndarray:
    on = labels == phase
    return np.flatnonzero(on & ~np.concatenate(([False], on[:-1])))


def _seen_within(labels: np.ndarray, code: int, lag_n: int, ahead: bool) -> np.ndarray:
    """Where ``labels`` has ``code`` somewhere in the ``lag_n`` samples after (or before) each."""
    hit = (labels == code).astype(np.int64)
    c = np.concatenate(([0], np.cumsum(hit)))
    i = np.arange(labels.size)
    lo = i if ahead else np.maximum(i - lag_n, 0)
    hi = np.minimum(i + lag_n, labels.size - 1) if ahead else i
    return (c[hi + 1] - c[lo]) > 0


def phase_counts(rec: StickSlipRecord, pred: np.ndarray, label_tolerance_s: float) -> np.ndarray:
    """Per phase: right predictions, predictions, recalled truths, truths (rows by phase code).

    Additive over records, so scores of any set of records are sums (see :func:`score_phases`).
    """
    period = float(np.median(np.diff(rec.t_s))) if rec.t_s.size > 1 else 1.0
    lag_n = round(label_tolerance_s / period)
    counts = np.zeros((len(PHASES), 4))
    for code in range(len(PHASES)):
        pred_here, true_here = pred == code, rec.truth == code
        counts[code] = (
            np.sum(pred_here & _seen_within(rec.truth, code, lag_n, ahead=False)),
            np.sum(pred_here),
            np.sum(true_here & _seen_within(pred, code, lag_n, ahead=True)),
            np.sum(true_here),
        )
    return counts


def precision_recall(counts: np.ndarray) -> dict[str, dict[str, float]]:
    """``{phase: {"precision", "recall"}}`` from summed :func:`phase_counts`."""
    out = {}
    for code, name in enumerate(PHASES):
        right, n_pred, recalled, n_true = counts[code]
        out[name] = {
            "precision": float(right / n_pred) if n_pred else 0.0,
            "recall": float(recalled / n_true) if n_true else 0.0,
        }
    return out


def score_phases(
    records: list[StickSlipRecord],
    predictions: list[np.ndarray],
    match_window_s: float,
    label_tolerance_s: float,
) -> dict[str, object]:
    """Per-phase precision and recall, slip latency (ms, median) and false alarms per minute.

    Sample by sample, with the lag a real-time reading of a 3 Hz pad cannot avoid allowed for:
    a predicted phase is right if the truth had it within ``label_tolerance_s`` before; a true
    phase is recalled if the prediction has it within ``label_tolerance_s`` after. A true slip
    onset is found if a predicted slip starts within ``match_window_s`` after it (its delay is
    the latency); a predicted slip onset farther than that from every true slip sample is a
    false alarm.
    """
    counts = sum(
        (
            phase_counts(rec, p, label_tolerance_s)
            for rec, p in zip(records, predictions, strict=True)
        ),
        np.zeros((len(PHASES), 4)),
    )
    phases = precision_recall(counts)
    delays, alarms, minutes = [], 0, 0.0
    for rec, p in zip(records, predictions, strict=True):
        t = rec.t_s
        minutes += (t[-1] - t[0]) / 60.0
        true_on, pred_on = _onsets(rec.truth, SLIP), _onsets(p, SLIP)
        for i in true_on:
            later = pred_on[(t[pred_on] >= t[i]) & (t[pred_on] <= t[i] + match_window_s)]
            if later.size:
                delays.append(t[later[0]] - t[i])
        slip_t = t[rec.truth == SLIP]
        for j in pred_on:
            near = slip_t.size and np.min(np.abs(slip_t - t[j])) <= match_window_s
            alarms += not near
    return {
        "phases": phases,
        "latency_ms": float(np.median(delays) * 1e3) if delays else None,
        "false_alarms_per_min": alarms / minutes if minutes else 0.0,
        "slips_found": len(delays),
        "slips_true": int(sum(_onsets(r.truth, SLIP).size for r in records)),
    }
