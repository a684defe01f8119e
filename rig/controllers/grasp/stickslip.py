"""Stick, pre-slip and slip on the tactile pad (thesis ch. I 3, Figs. 6-7): twin, classifier, score.

Numpy only.

- :func:`simulate_stick_slip` is the loading-machine test of Fig. 6 on the twin: an indenter
  pressed to ``F0`` moves sideways at a uniform speed ``v``; the ridge (lateral stiffness
  ``k_r``, damping ``c_r``, per material) carries it through a LuGre contact
  (``zeta' = v_rel - sigma0 |v_rel| zeta / g(v_rel)``, Stribeck ``g``), with the ridge tip
  quasi-static, ``k_r z + c_r z' = sigma0 zeta + sigma1 zeta'``, ``v_rel = v - z'``; solved by
  the same semi-implicit step as :class:`rig.controllers.grasp.lugre.GraspContact`. The pad
  (:class:`rig.controllers.grasp.tactile.TactileSensor`) sees the ridge's deflection ``z`` and
  ``F0``.
  The truth is the share of the stage's motion that slides at the contact (the relative motion
  less the contact bristles' elastic give): stick, pre-slip (the contact creeps while the ridge
  still follows), slip (sliding as fast as the stage or faster: the ridge springs back).
- :class:`PhaseClassifier` labels each board sample from the intensity alone, in real time.
- :class:`DerivativeBaseline` is the named baseline: slip when ``|dI/dt|`` passes a threshold.
- :func:`score_phases` gives per-phase precision and recall, detection latency and false
  alarms per minute.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from rig.config import TactileConfig
from rig.controllers.grasp.tactile import TactileSensor

STICK, PRE_SLIP, SLIP = 0, 1, 2
PHASES = ("stick", "pre_slip", "slip")


@dataclass(frozen=True)
class StickSlipTest:
    """The loading-machine test (``configs/tactile/stickslip.yaml``)."""

    stage_speed_mm_s: float
    rest_s: float
    duration_s: float
    dt_s: float
    contact_stiffness_n_per_mm: float
    contact_damping_n_s_per_mm: float
    stribeck_velocity_mm_s: float
    pre_slip_share: float
    slip_share: float


@dataclass(frozen=True)
class StickSlipRecord:
    """One test: board samples (time, I/I0) with the twin's phase at each, and the ridge's z."""

    t_s: np.ndarray
    ratio: np.ndarray
    truth: np.ndarray
    deformation_mm: np.ndarray


def simulate_stick_slip(
    tac: TactileConfig,
    test: StickSlipTest,
    mu_static: float,
    mu_coulomb: float,
    normal_force_n: float,
    seed: int,
) -> StickSlipRecord:
    """Run the Fig. 6 test once on ``tac`` (its ``material``); see the module notes."""
    k_r = tac.materials[tac.material].lateral_stiffness_n_per_mm
    c_r = tac.lateral_damping_n_s_per_mm
    s0, s1 = test.contact_stiffness_n_per_mm, test.contact_damping_n_s_per_mm
    sensor = TactileSensor(tac, np.random.default_rng(seed))
    dt = test.dt_s
    n = round(test.duration_s / dt)
    z = zeta = 0.0
    v_rel = 0.0
    t_out, r_out, ph_out, z_out = [], [], [], []
    last_t = -math.inf
    for i in range(n + 1):
        t = i * dt
        v = test.stage_speed_mm_s if t >= test.rest_s else 0.0
        s = v_rel / test.stribeck_velocity_mm_s
        g = normal_force_n * (mu_coulomb + (mu_static - mu_coulomb) * math.exp(-s * s))
        r = 1.0 / (1.0 + dt * s0 * abs(v_rel) / g)
        rhs = s0 * r * (zeta + dt * v) + s1 * (r * (zeta + dt * v) - zeta) / dt - k_r * z
        w = rhs / (k_r * dt + c_r + s0 * r * dt + s1 * r)
        zeta_new = r * (zeta + dt * (v - w))
        v_rel = v - w
        # What slides: the relative motion less the contact bristles' elastic give.
        share = (v_rel - (zeta_new - zeta) / dt) / v if v > 0 else 0.0
        zeta = zeta_new
        z += dt * w
        sensor.advance(t, dt, normal_force_n, z)
        ts, value = sensor.sample()
        if ts > last_t:
            last_t = ts
            phase = STICK
            if share >= test.slip_share:
                phase = SLIP
            elif share >= test.pre_slip_share:
                phase = PRE_SLIP
            t_out.append(ts)
            r_out.append(value)
            ph_out.append(phase)
            z_out.append(z)
    return StickSlipRecord(
        t_s=np.array(t_out),
        ratio=np.array(r_out),
        truth=np.array(ph_out, dtype=int),
        deformation_mm=np.array(z_out),
    )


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

    def __init__(self, tac: TactileConfig, window_s: float | None = None) -> None:
        c = tac.classifier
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
    phases: dict[str, dict[str, float]] = {}
    counts = np.zeros((len(PHASES), 4))  # right predictions, predictions, recalled, truths
    for rec, p in zip(records, predictions, strict=True):
        period = float(np.median(np.diff(rec.t_s))) if rec.t_s.size > 1 else 1.0
        lag_n = round(label_tolerance_s / period)
        for code in range(len(PHASES)):
            pred_here, true_here = p == code, rec.truth == code
            counts[code] += (
                np.sum(pred_here & _seen_within(rec.truth, code, lag_n, ahead=False)),
                np.sum(pred_here),
                np.sum(true_here & _seen_within(p, code, lag_n, ahead=True)),
                np.sum(true_here),
            )
    for code, name in enumerate(PHASES):
        right, n_pred, recalled, n_true = counts[code]
        phases[name] = {
            "precision": float(right / n_pred) if n_pred else 0.0,
            "recall": float(recalled / n_true) if n_true else 0.0,
        }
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
