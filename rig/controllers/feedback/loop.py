"""The part every estimator-fed controller shares: a rig, a fixed-rate loop, its feedback.

:class:`EstimatorLoop` drives the :class:`~rig.interfaces.Rig` its caller built and the live
estimators a controller uses: every tick it reads the motors and the photodiode, feeds the
estimators' streaming front end (the align stage's feature code) and returns the estimates; the
controller writes commands through the clamps of :mod:`rig.controllers.safety`. Truth (twin
only) is kept for the run's figures, never for the controller. Given a
:class:`~rig.interfaces.LiveSink` (``live=``, or an enclosing
:func:`~rig.interfaces.live_sink_scope`'s) the loop shows itself there as it runs. See
docs/controllers.md, "Estimator-fed loops", and docs/live.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rig.config import ConfigError, RigConfig
from rig.controllers.safety import CommandLimits, InputWatchdog
from rig.estimator import Estimate, LiveEstimator, session_estimators
from rig.estimator.front_end import StreamingFrontEnd
from rig.estimator.session_calibration import (
    ROUTINE_HOLD_S,
    ROUTINE_PHASES,
    ROUTINE_REST_S,
    fit_session,
    known_values,
    stall_reason,
)
from rig.features import rest_loads_from_samples
from rig.interfaces import LiveSink, Rig, current_live_sink
from rig.kinematics import tendon_commands_from_total, ticks_from_mm

#: ``make_rig(rig_cfg) -> Rig``: the devices for ``rig_cfg.kind`` (the twin, the hardware), built
#: by the controller's caller and seeded by ``rig_cfg.seed``; a controller builds none itself.
RigFactory = Callable[[RigConfig], Rig]


def _check_span(key: str, value: float) -> None:
    """A loop over ``value`` seconds ends only if it is a finite number >= 0."""
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"EstimatorLoop: {key} must be a finite number >= 0, got {value!r}")


@dataclass
class Feedback:
    """One tick's feedback: the loop time, the estimates by target, the raw photodiode count."""

    t_s: float
    estimates: dict[str, Estimate]
    counts: float
    valid: bool
    reason: str


@dataclass
class EstimatorLoop:
    """A rig driven at ``rate_hz`` with live estimators fed from its raw streams.

    Parameters
    ----------
    rig_cfg
        The rig; its ``motor`` section gives travel limits and geometry.
    rig
        Its devices, built by the caller for ``rig_cfg.kind`` (the twin or the hardware; the loop
        builds none itself).
    estimators
        Live estimators by name (they share one front end: the first one's); may be empty
        for a controller on raw photodiode feedback.
    rate_hz
        Control rate (the motors' state rate on the rig).
    stale_after_s
        Watchdog timeout on valid feedback.
    live
        Where to show the loop as it runs; ``None``: the enclosing
        :func:`~rig.interfaces.live_sink_scope`'s sink, if any.
    session, labels, allow_uncalibrated
        With ``session``, each estimator is replaced by its target's newest version calibrated
        to that session with ``labels``, from the same models folder
        (:meth:`rig.estimator.EstimatorBank.load`: a target without one is refused unless
        ``allow_uncalibrated``); :meth:`versions` says what runs.
    """

    rig_cfg: RigConfig
    estimators: dict[str, LiveEstimator]
    rate_hz: float = 50.0
    stale_after_s: float = 0.2
    live: LiveSink | None = None
    session: str | None = None
    labels: str = "camera"
    allow_uncalibrated: bool = False
    rig: Rig = field(kw_only=True)
    truth: list[dict[str, Any]] = field(default_factory=list, init=False)
    t0_ns: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        # Every wait of the loop is one tick: a rate that is not a finite positive number would
        # make it wait forever or never, and a loop on it never end.
        for key in ("rate_hz", "stale_after_s"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(
                    f"EstimatorLoop.{key}: must be a finite number > 0, got {value!r}"
                )
        if self.session is not None and self.estimators:
            self.estimators = session_estimators(
                self.estimators, self.session, self.labels, self.allow_uncalibrated
            )
        if self.rig.kind not in ("twin", "hardware"):
            raise ValueError(
                f"rig.kind: controllers run on 'twin' or 'hardware', not {self.rig.kind!r}"
            )
        if self.estimators:
            self.front_end = next(iter(self.estimators.values())).front_end
        else:
            self.front_end = StreamingFrontEnd(
                self.rig_cfg.motor,
                self.rig_cfg.board,
                tendon_compliance_mm_per_n=self.rig_cfg.finger.tendon_compliance_mm_per_n,
            )
        for est in self.estimators.values():
            est.front_end = self.front_end
        lo, hi = self.rig_cfg.motor.safe_travel_mm
        self.travel = CommandLimits(lo, hi)
        self.watchdog = InputWatchdog(self.stale_after_s)
        self.n_clamped = 0
        #: Per target: ``"calibrated"`` or ``"uncalibrated: <why>"`` (:meth:`calibrate`).
        self.calibration_status = {
            name: "calibrated" if est.calibrated else "uncalibrated"
            for name, est in self.estimators.items()
        }
        self._k = 0
        self._t_photo_s = 0.0
        if self.live is None:
            self.live = current_live_sink()
        self._shown_trip = self._shown_clamp = False

    def versions(self) -> dict[str, dict[str, Any]]:
        """What each estimator runs, by target (:meth:`rig.estimator.EstimatorBank.versions`:
        ``path``, ``version``, ``manifest_sha256``, ``session``, ``labels``)."""
        return {e.target: e.version_record() for e in self.estimators.values()}

    # ---------------------------------------------------------------------------- time
    def now_s(self) -> float:
        """Seconds since :meth:`start`, on the rig's host clock."""
        return (self.rig.clock.now_ns() - self.t0_ns) * 1e-9

    def tick(self) -> float:
        """Sleep until the next control tick; return its time in seconds."""
        self._k += 1
        due = self.t0_ns + round(self._k * 1e9 / self.rate_hz)
        self.rig.clock.sleep_until_ns(due)
        return (due - self.t0_ns) * 1e-9

    # ------------------------------------------------------------------------ commands
    def command_total(self, total_deg: float) -> None:
        """Send the tendon travel that closes the finger to ``total_deg`` (clamped)."""
        _, flexor_mm, extensor_mm = tendon_commands_from_total(float(total_deg))
        f, cf = self.travel.clamp(float(flexor_mm))
        e, ce = self.travel.clamp(float(extensor_mm))
        self.n_clamped += int(cf or ce)
        cmd = self.rig.motors.write_goal(
            round(float(ticks_from_mm(f))), round(float(ticks_from_mm(e)))
        )
        if self.live is not None:
            self._show("motor_command", cmd, cmd.host_time_ns)
            if (cf or ce) and not self._shown_clamp:
                self._event("warning", f"travel clamped (total {total_deg:.1f} deg)", "clamp")
            self._shown_clamp = bool(cf or ce)

    # ------------------------------------------------------------------------ lifecycle
    def start(self, rest_s: float = 1.0) -> float:
        """Start the rig, hold the rest pose ``rest_s`` and re-zero the front end; return I0.

        The camera is not started: controllers run on the estimator alone.
        """
        _check_span("rest_s", rest_s)
        for device in (self.rig.board, self.rig.stage, self.rig.motors):
            device.start()
        self.t0_ns = self.rig.clock.now_ns()
        counts: list[int] = []
        cell: list[float] = []
        loads: list[tuple[float, float]] = []
        while self.now_s() < rest_s:
            self.tick()
            self.rig.motors.write_goal(0, 0)
            samples = self.rig.board.read()
            if self.live is not None:
                for s in samples:
                    self._show("board", s, s.host_time_ns)
            if self.now_s() > 0.5 * rest_s:  # the first half may still carry the move to rest
                counts.extend(s.photodiode_counts for s in samples)
                cell.extend(s.tendon_force_n for s in samples if s.tendon_force_n is not None)
                st = self.rig.motors.read_state()
                loads.append((st.flexor_load, st.extensor_load))
            self._collect_truth()
        state = self.rig.motors.read_state()
        rest_loads = rest_loads_from_samples(*zip(*loads, strict=True)) if loads else None
        i0 = self.front_end.rezero(
            state.flexor_ticks, state.extensor_ticks, counts, rest_loads=rest_loads,
            rest_tendon_force_n=float(np.median(cell)) if cell else None,
        )  # fmt: skip
        self._event("info", f"I0 {i0:.1f} counts at rest", "i0", {"i0_counts": float(i0)})
        if self.estimators:  # what the estimates run on, in the live view's events
            versions = self.versions()
            text = ", ".join(f"{t} {v['version']}" for t, v in versions.items())
            self._event("info", f"models: {text}", "models", versions)
        return i0

    def calibrate(self, routine_s: float = 16.0) -> dict[str, str]:
        """Run the camera-free calibration routine and adapt the estimators in memory.

        Call right after :meth:`start`. The finger holds its rest (every joint against its
        0 deg stop, the tip free: the one pose physics fixes), then closes over the
        calibration range and releases it, as ``protocol.calibrate`` does in a capture; each
        estimator with a session prior is updated on what the rest shows
        (:mod:`rig.estimator.session_calibration`, ``labels="none"``). Returns, and keeps in
        :attr:`calibration_status`, a status per target: ``"calibrated"`` or
        ``"uncalibrated: <why>"``; an estimator that could not be calibrated stays as deployed.
        """
        _check_span("routine_s", routine_s)
        top = float(self.rig_cfg.finger.total_angle_deg[1])
        ramp_s = max((routine_s - ROUTINE_REST_S - 2 * ROUTINE_HOLD_S) / 2, 0.5)
        t0 = self.now_s()
        plan = [(0.0, 0.0), (ROUTINE_REST_S, 0.0), (ROUTINE_REST_S + ramp_s, top)]
        plan += [(plan[-1][0] + ROUTINE_HOLD_S, top), (plan[-1][0] + ROUTINE_HOLD_S + ramp_s, 0.0)]
        plan += [(plan[-1][0] + ROUTINE_HOLD_S, 0.0)]
        times, totals = np.array([p[0] for p in plan]), np.array([p[1] for p in plan])
        rows: dict[str, list[tuple[float, float, bool]]] = {n: [] for n in self.estimators}
        flexor_max = 0.0
        while (t := self.tick()) - t0 < times[-1]:
            total = float(np.interp(t - t0, times, totals))
            self.command_total(total)
            fb = self.feedback(t)
            try:
                feats = self.front_end.features(t)
            except Exception:  # no photodiode sample yet: the tick counts as not at rest
                feats = {}
            flexor_max = max(flexor_max, float(feats.get("flexor_mm", 0.0)))
            at_rest = 0.5 * ROUTINE_REST_S <= t - t0 < ROUTINE_REST_S and bool(feats)
            direction = float(feats.get("direction", 1.0))
            for name, e in fb.estimates.items():
                rows[name].append((float(e.value), direction, at_rest and bool(e.valid)))
        stalled = stall_reason(flexor_max, top, self.rig_cfg.finger)
        status: dict[str, str] = {}
        for name, est in self.estimators.items():
            prior = est.session_prior
            if stalled is not None:
                status[name] = f"uncalibrated: {stalled}"
            elif prior is None:
                status[name] = "uncalibrated: the model records no session prior"
            elif not any(r[2] for r in rows[name]):
                status[name] = "uncalibrated: no valid estimate at rest"
            else:
                value, direction, rest = (np.array(c) for c in zip(*rows[name], strict=True))
                phase = np.where(rest.astype(bool), ROUTINE_PHASES[0], ROUTINE_PHASES[1])
                known = known_values(est.target, phase, "none")
                est.adapt(fit_session(value, known, prior, "none", direction))
                status[name] = "calibrated"
        self.calibration_status = status
        self._event("info", f"session calibration: {status}", "calibration", dict(status))
        return status

    def arm_watchdog(self) -> InputWatchdog:
        """A fresh watchdog, from now on: moves before control starts (the approach to a
        posture outside the model's training range) must not count against the controller."""
        self.watchdog = InputWatchdog(self.stale_after_s)
        self._shown_trip = False
        return self.watchdog

    def stop(self) -> None:
        """Stop every device (motors first); safe to call twice."""
        self._show_trip()
        self.rig.stop()
        self._event("info", "control loop stopped", "stop")

    # ------------------------------------------------------------------------ live view
    def _show(self, stream: str, record: Any, t_ns: int) -> None:
        if self.live is not None:
            self.live.log(stream, record, int(t_ns))

    def _event(self, level: str, text: str, code: str, data: dict[str, Any] | None = None) -> None:
        if self.live is not None:
            event = {"level": level, "text": text, "code": code, "data": data or {}}
            self._show("event", event, self.rig.clock.now_ns())

    def _show_trip(self) -> None:
        if self.watchdog.reason is not None and not self._shown_trip:
            self._shown_trip = True
            self._event("error", f"watchdog: {self.watchdog.reason}", "watchdog")

    def _collect_truth(self) -> None:
        if self.rig.truth is not None:
            steps = [r for r in self.rig.truth() if r.get("source") == "step"]
            self.truth.extend(steps)
            if self.live is not None:
                for r in steps:
                    self._show("truth", r, r["t_ns"])

    # ------------------------------------------------------------------------ feedback
    def feedback(self, t_s: float) -> Feedback:
        """Read motors and photodiode, feed the front end, estimate every target."""
        state = self.rig.motors.read_state()
        self._show("motor_state", state, state.host_time_ns)
        self.front_end.update_motors(
            state.flexor_ticks,
            state.extensor_ticks,
            (state.host_time_ns - self.t0_ns) * 1e-9,
            state.flexor_load,
            state.extensor_load,
        )
        samples = self.rig.board.read()
        if self.live is not None:
            for s in samples:
                self._show("board", s, s.host_time_ns)
        counts = math.nan
        if samples:
            last = samples[-1]
            counts = float(last.photodiode_counts)
            self._t_photo_s = (last.host_time_ns - self.t0_ns) * 1e-9
            self.front_end.update_photodiode(counts, self._t_photo_s, last.tendon_force_n)
        self._collect_truth()
        estimates = {name: est.step(t_s) for name, est in self.estimators.items()}
        bad = [f"{name}: {e.reason}" for name, e in estimates.items() if not e.valid]
        if t_s - self._t_photo_s > self.stale_after_s:
            bad.append(f"photodiode: no sample for {t_s - self._t_photo_s:.3f} s")
        reason = "; ".join(bad)
        self.watchdog.feed(t_s, not bad, reason or "invalid")
        if self.live is not None:
            shown = {
                self.estimators[n].target: (e.value, e.std, e.valid, e.reason)
                for n, e in estimates.items()
            }
            self._show("estimates", shown, self.t0_ns + round(t_s * 1e9))
            self._show_trip()
        return Feedback(t_s, estimates, counts, not bad, reason)

    def truth_at(self, t_s: np.ndarray, key: str) -> np.ndarray:
        """A truth field interpolated at loop times ``t_s`` (NaN off the twin)."""
        if not self.truth:
            return np.full(np.shape(t_s), np.nan)
        t = (np.array([r["t_ns"] for r in self.truth], dtype=np.float64) - self.t0_ns) * 1e-9
        v = np.array([r[key] for r in self.truth], dtype=np.float64)
        return np.interp(t_s, t, v)
