"""The live estimator's streaming front end: raw rig samples in, the model's features out.

The features are made by the align stage's own functions (:mod:`rig.features`), so a model sees
the same numbers on the rig as in training. The front end holds the rest ticks, rest loads and
I0, which only :meth:`StreamingFrontEnd.rezero` at the rest pose sets, and the loading
direction; updates never raise. The readings it takes and the features it makes, with their
units and signs: docs/artifacts.md ("Loading on the rig").
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from numpy.typing import ArrayLike

from rig.config import BoardConfig, MotorConfig, default_rig, from_dict
from rig.estimator.manifest import ArtifactError
from rig.features import (
    DIRECTION_DEADBAND_MM,
    DIRECTION_SLIP_MM,
    DirectionTracker,
    LoadSmoother,
    flexor_tension_change_n,
    i0_from_rest_counts,
    intensity_ratio_from_counts,
    photodiode_v_from_counts,
    tendon_mm_from_ticks,
    tendon_stretch_mm_from_loads,
)

if TYPE_CHECKING:
    from rig.estimator.artifact import Artifact


class NotZeroedError(RuntimeError):
    """Features were asked for before :meth:`StreamingFrontEnd.rezero` or before any sample."""


def _num(value: Any) -> float:
    """A float, or NaN for anything that is not a number (the loop never raises)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


class StreamingFrontEnd:
    """Latest raw samples -> ``flexor_mm``, ``extensor_mm``, ``intensity_ratio``, ... .

    Parameters
    ----------
    motor, board
        Motor (ticks per revolution, pulley radius) and board (ADC bits, reference voltage)
        geometry; the repository's rig config when ``None``.
    direction_deadband_mm
        Deadband of the loading/unloading :class:`~rig.features.DirectionTracker`.
    direction_slip_mm
        Travel over which its direction turns after a flip (0: at once, as models trained on a
        sign direction read it).

    Examples
    --------
    >>> fe = StreamingFrontEnd()
    >>> fe.rezero(flexor_ticks=100, extensor_ticks=-50, rest_counts=[800, 801, 799])
    800.0
    >>> fe.update_motors(100 + 4096, -50, t_s=1.0)
    >>> fe.update_photodiode(400, t_s=1.01)
    >>> f = fe.features(now_s=1.02)
    >>> round(f["flexor_mm"], 3), f["intensity_ratio"], round(f["age_s"], 3)
    (50.265, 0.5, 0.02)
    """

    def __init__(
        self,
        motor: MotorConfig | None = None,
        board: BoardConfig | None = None,
        direction_deadband_mm: float = DIRECTION_DEADBAND_MM,
        tendon_compliance_mm_per_n: float | None = None,
        tension_source: str = "present_load",
        load_tau_s: float = 0.0,
        direction_slip_mm: float = DIRECTION_SLIP_MM,
    ) -> None:
        if tension_source not in ("present_load", "load_cell"):
            raise ValueError(
                f"tension_source: 'present_load' or 'load_cell', got {tension_source!r}"
            )
        #: Where the flexor's stretch comes from: the motor's present load, or the tendon's
        #: load cell where the board has one (``align.tension_source``, as the model was trained).
        self.tension_source = tension_source
        #: The tendon load cell's reading at rest and now (NaN: no cell, or not read).
        self.rest_tendon_force_n = math.nan
        self._tendon_force_n = math.nan
        self.motor = motor
        self.board = board
        self.tracker = DirectionTracker(direction_deadband_mm, direction_slip_mm)
        #: The present loads' low-pass before the stretch (``align.load_tau_s``, as trained).
        self.load_smoothers = (LoadSmoother(load_tau_s), LoadSmoother(load_tau_s))
        if tendon_compliance_mm_per_n is None:  # the prototype's fibre (configs/rig/common.yaml)
            tendon_compliance_mm_per_n = default_rig().finger.tendon_compliance_mm_per_n
        self.compliance_mm_per_n = float(tendon_compliance_mm_per_n)
        self.rest_ticks: tuple[float, float] | None = None
        self.i0_counts: float | None = None
        #: Present loads at the rest pose (NaN until a rezero gives them): the stretch's zero.
        self.rest_loads: tuple[float, float] = (math.nan, math.nan)
        self._flexor_mm = self._extensor_mm = math.nan
        self._counts = math.nan
        self._flexor_load = self._extensor_load = math.nan
        self._flexor_load_lp = self._extensor_load_lp = math.nan
        self._t_motor: float | None = None
        self._t_photo: float | None = None

    @classmethod
    def from_artifact(cls, artifact: Artifact) -> StreamingFrontEnd:
        """The front end with the parameters a model was trained with (its ``front_end``)."""
        fe = artifact.meta.get("front_end", {})
        # Written before the direction turned over travel: a sign.
        slip = fe.get("direction_slip_mm", 0.0)
        # The tracker's own rule (a finite travel >= 0), told here as the artifact's fault.
        if (
            isinstance(slip, bool)
            or not isinstance(slip, int | float)
            or not (math.isfinite(slip) and slip >= 0)
        ):
            raise ArtifactError(
                f"{artifact.path}: model.json front_end.direction_slip_mm is {slip!r} "
                "(want a travel >= 0, mm)"
            )
        motor = from_dict(MotorConfig, fe["motor"], "front_end.motor") if "motor" in fe else None
        board = from_dict(BoardConfig, fe["board"], "front_end.board") if "board" in fe else None
        return cls(
            motor,
            board,
            fe.get("direction_deadband_mm", DIRECTION_DEADBAND_MM),
            fe.get("tendon_compliance_mm_per_n"),
            fe.get("tension_source", "present_load"),
            # Written before the loads were smoothed: as read.
            float(fe.get("load_tau_s", 0.0)),
            float(slip),
        )

    @property
    def zeroed(self) -> bool:
        """Whether :meth:`rezero` has set the rest ticks and I0."""
        return self.rest_ticks is not None and self.i0_counts is not None

    def rezero(
        self,
        flexor_ticks: float,
        extensor_ticks: float,
        rest_counts: ArrayLike | None = None,
        *,
        i0_counts: float | None = None,
        rest_loads: tuple[float, float] | None = None,
        rest_tendon_force_n: float | None = None,
    ) -> float:
        """Call at the rest pose: hold these ticks as zero travel and take I0; returns I0.

        Parameters
        ----------
        flexor_ticks, extensor_ticks
            Motor ticks at the rest pose.
        rest_counts
            Photodiode counts sampled at rest; I0 is their median (:func:`i0_from_rest_counts`,
            the align stage's rule).
        i0_counts
            Or I0 itself (e.g. the session's recorded value).
        rest_loads
            The motors' present loads at the rest pose (:func:`rest_loads_from_samples` of the
            rest samples, the align stage's rule); without them the stretch features are NaN.

        Raises
        ------
        ValueError
            If neither or both of ``rest_counts`` and ``i0_counts`` are given, or I0 cannot be
            taken (no finite positive sample). A failed re-zero keeps the previous zero.
        """
        if (rest_counts is None) == (i0_counts is None):
            raise ValueError("rezero: give exactly one of rest_counts and i0_counts")
        i0 = i0_from_rest_counts(rest_counts) if rest_counts is not None else float(i0_counts)
        if not (math.isfinite(i0) and i0 > 0.0):
            raise ValueError(f"rezero: I0 must be finite and positive, got {i0}")
        rest = (float(flexor_ticks), float(extensor_ticks))
        if not all(math.isfinite(t) for t in rest):
            raise ValueError(f"rezero: rest ticks must be finite, got {rest}")
        self.rest_ticks, self.i0_counts = rest, i0
        loads = (math.nan, math.nan) if rest_loads is None else rest_loads
        self.rest_loads = (_num(loads[0]), _num(loads[1]))
        self.rest_tendon_force_n = (
            math.nan if rest_tendon_force_n is None else _num(rest_tendon_force_n)
        )
        self.tracker.reset()
        self._flexor_mm = self._extensor_mm = math.nan
        self._counts = math.nan
        self._t_motor = self._t_photo = None
        return i0

    def update_motors(
        self,
        flexor_ticks: Any,
        extensor_ticks: Any,
        t_s: float,
        flexor_load: Any = math.nan,
        extensor_load: Any = math.nan,
    ) -> None:
        """Feed one motor state sampled at ``t_s``: tendon ticks and the present loads the bus
        reads with them (NaN when not read); never raises.

        Parameters
        ----------
        flexor_ticks, extensor_ticks
            Motor ticks, positive closes the finger (flexor taken up, extensor released).
        t_s
            Seconds, on the loop's clock.
        flexor_load, extensor_load
            Present loads, 0.1 % of stall torque: the flexor's positive as it pulls, the
            extensor's negative as it holds back.

        Ignored before :meth:`rezero` (travel is only defined from the rest pose).
        """
        self._flexor_load, self._extensor_load = _num(flexor_load), _num(extensor_load)
        t = _num(t_s)
        self._flexor_load_lp = self.load_smoothers[0].update(t, self._flexor_load)
        self._extensor_load_lp = self.load_smoothers[1].update(t, self._extensor_load)
        if self.rest_ticks is None:
            return
        flexor = float(tendon_mm_from_ticks(_num(flexor_ticks), self.rest_ticks[0], self.motor))
        self._flexor_mm = flexor
        self._extensor_mm = float(
            tendon_mm_from_ticks(_num(extensor_ticks), self.rest_ticks[1], self.motor)
        )
        self.tracker.update(flexor)
        self._t_motor = _num(t_s)

    def update_photodiode(self, counts: Any, t_s: float, tendon_force_n: Any = None) -> None:
        """Feed the latest photodiode ADC count (the board's moving average; falls as the fibre
        bends or is pressed) at ``t_s`` (s, the loop's clock), and the tendon load cell's
        reading of the same line where the board has one (N, tension positive)."""
        self._counts = _num(counts)
        self._t_photo = _num(t_s)
        if tendon_force_n is not None:
            self._tendon_force_n = _num(tendon_force_n)

    def features(self, now_s: float | None = None) -> dict[str, float]:
        """Every feature a model may take, from the latest samples, plus their ``age_s``.

        ``age_s`` is ``now_s`` minus the older of the latest motor and photodiode sample
        times (``now_s`` defaults to the newer one, so the age is then the skew between them).

        Raises
        ------
        NotZeroedError
            Before :meth:`rezero`, or before both a motor and a photodiode sample arrived.
        """
        if not self.zeroed:
            raise NotZeroedError("front end not zeroed: call rezero() at the rest pose")
        if self._t_motor is None or self._t_photo is None:
            raise NotZeroedError("no motor or photodiode sample since the last rezero()")
        assert self.i0_counts is not None
        stretch_f, stretch_e = tendon_stretch_mm_from_loads(
            self._flexor_load_lp, self._extensor_load_lp, self.rest_loads,
            self.compliance_mm_per_n, self.motor,
        )  # fmt: skip
        if self.tension_source == "load_cell":
            # The cell where it reads, present load otherwise: align's own rule.
            change_n = flexor_tension_change_n(
                self._flexor_load_lp, self.rest_loads[0], self._tendon_force_n,
                self.rest_tendon_force_n, self.motor,
            )  # fmt: skip
            stretch_f = self.compliance_mm_per_n * float(change_n)
        newest = max(self._t_motor, self._t_photo)
        now = newest if now_s is None else _num(now_s)
        return {
            "flexor_mm": self._flexor_mm,
            "extensor_mm": self._extensor_mm,
            "intensity_ratio": float(intensity_ratio_from_counts(self._counts, self.i0_counts)),
            "photodiode_v": float(photodiode_v_from_counts(self._counts, self.board)),
            "direction": float(self.tracker.direction),
            "flexor_load": self._flexor_load,
            "extensor_load": self._extensor_load,
            "flexor_stretch_mm": float(stretch_f),
            "extensor_stretch_mm": float(stretch_e),
            "age_s": now - min(self._t_motor, self._t_photo),
        }
