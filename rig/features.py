"""Model features from the raw quantities the rig reports: one implementation for both sides.

The align stage (:mod:`pipeline.align`) makes the dataset's columns with these functions and the
live estimator's front end (:mod:`rig.estimator.front_end`) makes the same features from the
streaming values with the very same code, so a model never sees a feature computed one way in
training and another on the rig. Numpy only: this module runs in the control loop.
See docs/design.md §1 and §5.
"""

from __future__ import annotations

import bisect
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rig.config import BoardConfig, FingerConfig, MotorConfig
from rig.kinematics import (
    JointSpread,
    joint_angles_from_total,
    kinematic_inverse_tables,
    mm_from_ticks,
    tendon_n_from_load_units,
    total_from_tendons_deg,
)

FloatArray = NDArray[np.float64]

#: Units of every feature a model may use (artifact metadata, dataset docs).
FEATURE_UNITS: dict[str, str] = {
    "flexor_mm": "mm",
    "extensor_mm": "mm",
    "intensity_ratio": "1",
    "photodiode_v": "V",
    "direction": "1",
    # Motor present load as the XL430 reports it (0.1 % of stall torque): a tendon-tension proxy.
    "flexor_load": "0.1%",
    "extensor_load": "0.1%",
    # Tendon elongation since the rest pose, from the load change (tendon_stretch_mm_from_loads).
    "flexor_stretch_mm": "mm",
    "extensor_stretch_mm": "mm",
}

#: Flexor displacement change (mm) that flips the loading direction: about 2 motor ticks on the
#: 8 mm pulley, above the encoder's read noise, far below one 5 deg sweep step.
DIRECTION_DEADBAND_MM = 0.03
#: Flexor travel (mm) over which the direction turns from one branch to the other once it has
#: flipped: the motor side unloads through the sheath's capstan band before the joints follow,
#: so the friction reverses over travel, not at once. Chosen on ``make all``'s
#: sessions (``make study-direction``, docs/session_calibration.md "The turn at a reversal").
DIRECTION_SLIP_MM = 0.5


def tendon_mm_from_ticks(
    ticks: ArrayLike, rest_ticks: ArrayLike = 0, motor: MotorConfig | None = None
) -> FloatArray:
    """Tendon displacement (mm, positive closes) from motor ticks and the ticks at the rest pose.

    Examples
    --------
    >>> float(tendon_mm_from_ticks(4096 + 10, rest_ticks=10))  # one turn of the 8 mm pulley
    50.26548245743669
    """
    return mm_from_ticks(np.asarray(ticks, dtype=np.float64) - np.asarray(rest_ticks), motor)


def photodiode_v_from_counts(counts: ArrayLike, board: BoardConfig | None = None) -> FloatArray:
    """Photodiode amplifier voltage from ADC counts (``adc_bits`` over ``0..vref_v``).

    Examples
    --------
    >>> float(photodiode_v_from_counts(512))  # half scale of the Uno's 10-bit ADC on 5 V
    2.5
    """
    bits, vref = (10, 5.0) if board is None else (board.adc_bits, board.vref_v)
    return np.asarray(counts, dtype=np.float64) * (vref / float(1 << bits))


def i0_from_rest_counts(counts: ArrayLike) -> float:
    """I0, the reference intensity: the median photodiode count over the rest phase.

    The median, not the mean, so a glitch sample during the rest phase does not move the
    reference every ratio of the session is taken against.

    Raises
    ------
    ValueError
        If there is no finite, positive sample to take I0 from.
    """
    c = np.asarray(counts, dtype=np.float64)
    c = c[np.isfinite(c)]
    if c.size == 0:
        raise ValueError("I0: no photodiode samples in the rest phase")
    i0 = float(np.median(c))
    if i0 <= 0.0:
        raise ValueError(f"I0: the rest-phase photodiode median is {i0} counts (LED off?)")
    return i0


def intensity_ratio_from_counts(counts: ArrayLike, i0_counts: float) -> FloatArray:
    """Intensity ratio I/I0 (1 at the rest pose, falling as the fibre bends, stretches, is
    pinched). ``10 log10`` of it is the loss L of eq. 33."""
    return np.asarray(counts, dtype=np.float64) / float(i0_counts)


def features_from_raw(
    flexor_ticks: ArrayLike,
    extensor_ticks: ArrayLike,
    photodiode_counts: ArrayLike,
    *,
    i0_counts: float,
    rest_ticks: tuple[float, float] = (0.0, 0.0),
    motor: MotorConfig | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The thesis's three inputs ``(flexor_mm, extensor_mm, intensity_ratio)`` from raw values.

    Parameters
    ----------
    flexor_ticks, extensor_ticks
        Motor positions, tendon ticks (positive closes).
    photodiode_counts
        Photodiode ADC counts, sampled at the same instants.
    i0_counts
        The session's I0 (:func:`i0_from_rest_counts`).
    rest_ticks
        Flexor and extensor ticks at the rest pose.
    motor
        Motor geometry (ticks per revolution, pulley radius); the prototype's when ``None``.
    """
    return (
        tendon_mm_from_ticks(flexor_ticks, rest_ticks[0], motor),
        tendon_mm_from_ticks(extensor_ticks, rest_ticks[1], motor),
        intensity_ratio_from_counts(photodiode_counts, i0_counts),
    )


def rest_loads_from_samples(
    flexor_load: ArrayLike, extensor_load: ArrayLike
) -> tuple[float, float]:
    """The motors' present loads at the rest pose: the median of each over the rest samples
    (NaN for a motor with no finite sample), the zero of :func:`tendon_stretch_mm_from_loads`."""
    out = []
    for v in (flexor_load, extensor_load):
        x = np.asarray(v, dtype=np.float64).ravel()
        x = x[np.isfinite(x)]
        out.append(float(np.median(x)) if x.size else float("nan"))
    return out[0], out[1]


#: Time constant of the causal low-pass the motors' present loads pass before the stretch
#: (:func:`smooth_loads`, :class:`LoadSmoother`), s. Assumed: the present load's read noise
#: (1.5 units, 0.26 N of tendon on the twin) reaches the stretch prior's angles as per-frame
#: scatter no session curve removes; a few motor samples of memory narrow it and lag the
#: tendon's tension by 0.05 s (``make study-daily-path`` measures what it buys).
LOAD_TAU_S = 0.05


def smooth_loads(t_s: ArrayLike, load: ArrayLike, tau_s: float = LOAD_TAU_S) -> FloatArray:
    """The causal exponential low-pass of a present-load series over its sample times (the
    offline form of :class:`LoadSmoother`, the same rule sample for sample; a NaN sample is
    skipped, ``tau_s`` 0 returns the series).

    >>> smooth_loads([0.0, 0.1, 0.2], [0.0, 10.0, 10.0], tau_s=0.1).round(3).tolist()
    [0.0, 6.321, 8.647]
    """
    x = np.asarray(load, np.float64).ravel()
    if tau_s <= 0 or x.size == 0:
        return x.copy()
    smoother = LoadSmoother(tau_s)
    t = np.asarray(t_s, np.float64).ravel()
    return np.fromiter(
        (smoother.update(ti, xi) for ti, xi in zip(t, x, strict=True)), np.float64, x.size
    )


class LoadSmoother:
    """Causal exponential low-pass of one present load in time: each sample moves the state by
    ``1 - exp(-dt / tau_s)`` of its difference from it (the first sets it); NaN samples are
    skipped. ``tau_s`` 0 passes every sample through.

    >>> f = LoadSmoother(tau_s=0.1)
    >>> [round(f.update(t, v), 3) for t, v in ((0.0, 0.0), (0.1, 10.0), (0.2, float("nan")))]
    [0.0, 6.321, 6.321]
    """

    def __init__(self, tau_s: float = LOAD_TAU_S) -> None:
        self.tau_s = float(tau_s)
        self.reset()

    def reset(self) -> None:
        """Forget the history."""
        self.value = float("nan")
        self._t: float | None = None

    def update(self, t_s: float, load: float) -> float:
        """Feed one sample at ``t_s`` (s) and return the smoothed load."""
        x, t = float(load), float(t_s)
        if not np.isfinite(x):
            return self.value
        if self.tau_s <= 0 or self._t is None or not np.isfinite(self.value):
            self.value, self._t = x, t
            return x
        dt = max(t - self._t, 0.0)
        self._t = t
        self.value += (1.0 - math.exp(-dt / self.tau_s)) * (x - self.value)
        return self.value


def tendon_stretch_mm_from_loads(
    flexor_load: ArrayLike,
    extensor_load: ArrayLike,
    rest_loads: tuple[float, float],
    compliance_mm_per_n: float,
    motor: MotorConfig | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Elongation of each tendon since the rest pose (mm, positive when it lengthens), from the
    change of the motors' present load and the fibre's compliance (ch. V 3: 0.35 mm/N).

    The motors wind tendon, the joints take up what the fibre does not stretch: the path the
    joints close is the flexor travel minus its stretch, the extensor release plus its
    stretch (:class:`KinematicPrior` with ``stretch=True``). The flexor's load is positive as
    it pulls, the extensor's negative as it holds back, so its tension is minus its load.

    Examples
    --------
    >>> f, e = tendon_stretch_mm_from_loads(20, -4, (10.0, -8.0), compliance_mm_per_n=0.35)
    >>> round(float(f), 4), round(float(e), 4)
    (0.6125, -0.245)
    """
    per_n = float(compliance_mm_per_n)
    df_n = tendon_n_from_load_units(np.asarray(flexor_load, np.float64) - rest_loads[0], motor)
    de_n = tendon_n_from_load_units(rest_loads[1] - np.asarray(extensor_load, np.float64), motor)
    return per_n * df_n, per_n * de_n


class DirectionTracker:
    """The loading direction from the flexor displacement: +1 loading, -1 unloading.

    The branch flips only once the displacement has moved ``deadband_mm`` against it from its
    extreme, so encoder noise during a dwell does not chatter; the direction then turns to the
    new branch over the travel, ``d <- b + (d - b) exp(-|dx| / slip_mm)`` (a Dahl state), the
    way the sheath's friction reverses. It starts at +1 (loading); ``slip_mm=0`` turns at once.

    Examples
    --------
    >>> d = DirectionTracker(deadband_mm=0.1, slip_mm=0.0)
    >>> [d.update(x) for x in (0.0, 0.5, 1.0, 0.95, 0.8, 0.85, 1.0)]
    [1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0]
    >>> d = DirectionTracker(deadband_mm=0.1, slip_mm=0.2)
    >>> [round(d.update(x), 2) for x in (0.0, 1.0, 0.95, 0.8, 0.6, 0.2)]
    [1.0, 1.0, 1.0, -0.26, -0.73, -0.96]
    """

    def __init__(
        self, deadband_mm: float = DIRECTION_DEADBAND_MM, slip_mm: float = DIRECTION_SLIP_MM
    ) -> None:
        self.deadband_mm = float(deadband_mm)
        self.slip_mm = float(slip_mm)
        for name, v in (("deadband_mm", self.deadband_mm), ("slip_mm", self.slip_mm)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"DirectionTracker: {name} must be a travel >= 0 mm, got {v}")
        self.reset()

    def reset(self) -> None:
        """Forget the history (a re-zero at the rest pose)."""
        #: The branch (+1 or -1) and the direction turning towards it.
        self.branch = 1
        self.direction = 1.0
        self._extreme: float | None = None
        self._last = math.nan
        self._at_extreme = 1.0

    def update(self, flexor_mm: float) -> float:
        """Feed one displacement (NaN is ignored) and return the current direction."""
        x = float(flexor_mm)
        if not np.isfinite(x):
            return self.direction
        if self._extreme is None:
            self._extreme = self._last = x
            self._at_extreme = self.direction
            return self.direction
        moved, self._last = abs(x - self._last), x
        beyond = x > self._extreme if self.branch > 0 else x < self._extreme
        if beyond or abs(x - self._extreme) > self.deadband_mm:
            if not beyond:
                # Flipped: the whole travel from the extreme turns towards the new branch, at
                # any sampling of it (the deadband only decides when the flip is seen).
                self.branch = -self.branch
                self.direction, moved = self._at_extreme, abs(x - self._extreme)
            self.direction = self._turn(self.direction, moved)
            self._extreme, self._at_extreme = x, self.direction
        return self.direction

    def _turn(self, direction: float, moved_mm: float) -> float:
        b = float(self.branch)
        if self.slip_mm == 0.0:
            return b
        return b + (direction - b) * math.exp(-moved_mm / self.slip_mm)


def direction_from_flexor_mm(
    flexor_mm: ArrayLike,
    deadband_mm: float = DIRECTION_DEADBAND_MM,
    slip_mm: float = DIRECTION_SLIP_MM,
) -> NDArray[np.float64]:
    """:class:`DirectionTracker` over a whole series (the offline form of the same rule)."""
    tracker = DirectionTracker(deadband_mm, slip_mm)
    x = np.asarray(flexor_mm, dtype=np.float64).ravel()
    return np.fromiter((tracker.update(v) for v in x), dtype=np.float64, count=x.size)


#: Priors a model may learn its correction on (``model.prior``).
#: ``kinematics``: the nominal geometry on the motors' travels; ``kinematics_stretch``: the same
#: geometry on the path the joints close, the travels with each tendon's stretch taken out.
PRIOR_KINDS = ("none", "kinematics", "kinematics_stretch")
_JOINT_COLUMN = {"theta_dip_deg": 0, "theta_pip_deg": 1, "theta_mcp_deg": 2}


def prior_inputs(kind: str, target: str) -> tuple[str, ...]:
    """The features the prior ``kind`` of ``target`` reads (empty: no prior applies).

    >>> prior_inputs("kinematics_stretch", "theta_pip_deg")
    ('flexor_mm', 'extensor_mm', 'flexor_stretch_mm', 'extensor_stretch_mm')
    >>> prior_inputs("kinematics", "force_n")
    ()
    """
    if kind == "none" or (target != "theta_total_deg" and target not in _JOINT_COLUMN):
        return ()
    stretch = ("flexor_stretch_mm", "extensor_stretch_mm") if kind == "kinematics_stretch" else ()
    return ("flexor_mm", "extensor_mm", *stretch)


class KinematicPrior:
    """The nominal tendon-kinematics estimate of an angle target, from the two tendon travels.

    A residual model predicts ``target - prior(*inputs)``; train, evaluate and the live
    estimator add the same prior back, so the network only learns what the geometry does not
    explain (sheath friction, coupling, the session's own geometry) and falls back to the
    geometry where it has no data. With ``stretch`` the travels are first corrected by the
    tendons' elongation (:func:`tendon_stretch_mm_from_loads`): no learned number, and on the
    calibrated twin it is what transfers to an unseen session (docs/results.md, ``make results``).

    Parameters
    ----------
    target
        An angle column (``theta_total_deg`` or a joint).
    finger
        The geometry (the prototype's Table 6 when ``None``).
    stretch
        Take ``flexor_stretch_mm`` and ``extensor_stretch_mm`` as two more inputs.

    Examples
    --------
    >>> from rig.kinematics import tendon_commands_from_total
    >>> _, f, e = tendon_commands_from_total(60.0)
    >>> round(float(KinematicPrior("theta_total_deg")(f, e)), 3)
    60.0
    >>> p = KinematicPrior("theta_total_deg", stretch=True)
    >>> p.inputs
    ('flexor_mm', 'extensor_mm', 'flexor_stretch_mm', 'extensor_stretch_mm')
    >>> round(float(p(f + 0.2, e - 0.1, 0.2, 0.1)), 3)  # both tendons 0.1-0.2 mm longer
    60.0
    """

    def __init__(
        self, target: str, finger: FingerConfig | None = None, stretch: bool = False
    ) -> None:
        if target != "theta_total_deg" and target not in _JOINT_COLUMN:
            raise ValueError(f"kinematic prior: {target!r} is not an angle target")
        self.target = target
        self.finger = finger
        self.stretch = stretch
        self.inputs = prior_inputs("kinematics_stretch" if stretch else "kinematics", target)
        self._tables = kinematic_inverse_tables(finger)
        # Plain lists for :meth:`scalar`: bisect on a list beats np.interp's dispatch on one float.
        self._grid, self._flexor_tab, self._extensor_tab = (t.tolist() for t in self._tables)
        self._spread = JointSpread(finger)
        # The last (flexor, extensor, total) of :meth:`scalar`, shared by every prior built on
        # the same geometry (NaN never equals itself, so a NaN travel is never reused).
        self._memo = _TOTAL_MEMO.setdefault(repr(finger), [(math.nan, math.nan, math.nan, None)])
        self._joint = _JOINT_COLUMN.get(target)

    def __call__(
        self,
        flexor_mm: ArrayLike,
        extensor_mm: ArrayLike,
        flexor_stretch_mm: ArrayLike = 0.0,
        extensor_stretch_mm: ArrayLike = 0.0,
    ) -> FloatArray:
        if self.stretch:
            flexor_mm = np.subtract(flexor_mm, flexor_stretch_mm)
            extensor_mm = np.add(extensor_mm, extensor_stretch_mm)
        total = total_from_tendons_deg(flexor_mm, extensor_mm, tables=self._tables)
        if self.target == "theta_total_deg":
            return total
        return joint_angles_from_total(total, self.finger)[..., _JOINT_COLUMN[self.target]]

    def scalar(
        self,
        flexor_mm: float,
        extensor_mm: float,
        flexor_stretch_mm: float = 0.0,
        extensor_stretch_mm: float = 0.0,
    ) -> float:
        """The prior for one set of floats, as :meth:`__call__` gives it to rounding (~2 us)."""
        if self.stretch:
            flexor_mm = flexor_mm - flexor_stretch_mm
            extensor_mm = extensor_mm + extensor_stretch_mm
        # The angle targets of one bank share the travels: one inverse and one joint spread.
        # One tuple read and one written, so threads sharing the memo never see half of one.
        last = self._memo[0]
        if last[0] == flexor_mm and last[1] == extensor_mm:
            total, joints = last[2], last[3]
        else:
            grid = self._grid
            total = 0.5 * (
                _interp(flexor_mm, self._flexor_tab, grid)
                + _interp(extensor_mm, self._extensor_tab, grid)
            )
            joints = None
        if self._joint is None:
            if joints is None:
                self._memo[0] = (flexor_mm, extensor_mm, total, None)
            return total
        if joints is None:
            joints = self._spread(total)
            self._memo[0] = (flexor_mm, extensor_mm, total, joints)
        return joints[self._joint]


#: One ``[(flexor_mm, extensor_mm, total_deg, joints_deg or None)]`` per geometry (``repr`` of
#: the FingerConfig): the last scalar prior's travels and what they gave.
_TOTAL_MEMO: dict[str, list[tuple[Any, ...]]] = {}


def _interp(x: float, xp: list[float], fp: list[float]) -> float:
    """``np.interp`` for one float on increasing ``xp`` (clamped at both ends, NaN for NaN)."""
    if math.isnan(x):
        return math.nan
    i = bisect.bisect_right(xp, x)
    if i == 0:
        return fp[0]
    if i == len(xp):
        return fp[-1]
    x0, x1 = xp[i - 1], xp[i]
    return fp[i - 1] + (x - x0) * (fp[i] - fp[i - 1]) / (x1 - x0)


def make_prior(kind: str, target: str, finger: FingerConfig | None = None) -> KinematicPrior | None:
    """The prior ``kind`` for ``target``, or None (``"none"``, or a target it does not cover)."""
    if kind not in PRIOR_KINDS:
        raise ValueError(f"prior: {kind!r} is not one of {PRIOR_KINDS}")
    if not prior_inputs(kind, target):
        return None
    return KinematicPrior(target, finger, stretch=kind == "kinematics_stretch")


def flexor_tension_change_n(
    flexor_load: ArrayLike,
    rest_load: float,
    tendon_force_n: ArrayLike | None = None,
    rest_tendon_force_n: float | None = None,
    motor: MotorConfig | None = None,
) -> FloatArray:
    """Change of flexor tension since the rest pose, N: from the tendon load cell where it is
    fitted (``tendon_force_n`` finite), else from the motor's present load.

    The load cell reads tension directly; present load is the servo's current-based estimate
    (gear friction, offset, noise), so the cell is preferred sample by sample.

    Examples
    --------
    >>> flexor_tension_change_n([20, 20], 10.0, [2.5, float("nan")], 1.0).round(3).tolist()
    [1.5, 1.75]
    """
    from_load = tendon_n_from_load_units(np.asarray(flexor_load, np.float64) - rest_load, motor)
    if tendon_force_n is None or rest_tendon_force_n is None:
        return np.asarray(from_load, np.float64)
    cell = np.asarray(tendon_force_n, np.float64) - float(rest_tendon_force_n)
    return np.where(np.isfinite(cell), cell, from_load)
