"""Live estimates while a capture records: the exported models on the recorded streams.

A capture has no estimator in its loop; the live view runs one beside it, on the messages the
capture records. The session's first phase is a rest (every protocol starts with one): its
second half gives I0, the rest ticks and the rest loads (the align stage's and the controllers'
rule, :meth:`rig.controllers.feedback.loop.EstimatorLoop.start`), and from the next phase on every
motor state is followed by one estimate of every target
(:class:`rig.estimator.EstimatorBank`, the newest version of each under ``paths.models``, or
the session's calibrated versions where it has them: :func:`load_models`). ``/live/status``
names the versions (``models``: :meth:`rig.estimator.EstimatorBank.versions`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from rig.estimator import EstimatorBank
from rig.estimator.artifact import ArtifactError
from rig.features import rest_loads_from_samples

log = logging.getLogger(__name__)


def load_models(
    models_dir: str | Path, session: str | None = None, labels: str = "camera"
) -> EstimatorBank | None:
    """The bank the live estimates run on, or ``None`` (with the reason logged) when there are
    no models or they do not load.

    With ``session``: that session's calibrated versions (``load_all(session=...)``), its
    targets without one on their base version, marked uncalibrated; a session with no
    calibrated version at all (a session being recorded for the first time) runs the newest
    base versions, and a line says so. Without: the newest base versions.
    """
    root = Path(models_dir)
    if not root.is_dir() or not any(p.is_dir() for p in root.iterdir()):
        log.info("live view: no exported models in %s, so no live estimates", root)
        return None
    if session is not None:
        try:
            return EstimatorBank.load(root, session=session, labels=labels, allow_uncalibrated=True)
        except ArtifactError as exc:
            log.info("live view: %s; live estimates from the base versions", exc)
        except Exception as exc:
            log.warning("live view: models in %s do not load (%s): no live estimates", root, exc)
            return None
    try:
        return EstimatorBank.load(root)
    except Exception as exc:
        log.warning("live view: models in %s do not load (%s): no live estimates", root, exc)
        return None


class StreamEstimator:
    """Feeds a bank's front end from recorded messages and estimates on each motor state."""

    def __init__(self, bank: EstimatorBank) -> None:
        self.bank = bank
        self.fe = bank.front_end
        self.t0_ns: int | None = None
        self._phase: int | None = None
        self._rest: dict[str, list[Any]] = {"board": [], "motor": []}
        #: ``None`` until the rest is over; then ``"zeroed"`` or why not.
        self.status: str | None = None

    def _t(self, t_ns: int) -> float:
        if self.t0_ns is None:
            self.t0_ns = int(t_ns)
        return (int(t_ns) - self.t0_ns) * 1e-9

    def on_phase(self, payload: dict[str, Any]) -> None:
        """A ``/protocol/phase`` message: the end of the first rest re-zeroes the front end."""
        first = self._phase is None
        self._phase = int(payload.get("index", 0))
        if first and payload.get("kind") != "rest":
            self.status = "the session does not start at rest: no zero for the estimates"
        elif not first and self.status is None:
            self._rezero()

    def _rezero(self) -> None:
        board, motor = self._rest["board"], self._rest["motor"]
        self._rest = {"board": [], "motor": []}
        if not board or not motor:
            self.status = "no board or motor samples at rest"
            return
        t_lo, t_hi = min(board[0][0], motor[0][0]), max(board[-1][0], motor[-1][0])
        half = t_lo + 0.5 * (t_hi - t_lo)  # the first half may still carry the move to rest
        counts = [c for t, c, _ in board if t >= half]
        cell = [f for t, _, f in board if t >= half and f is not None]
        tail = [m for m in motor if m[0] >= half] or motor[-1:]
        loads = rest_loads_from_samples([m[3] for m in tail], [m[4] for m in tail])
        try:
            self.fe.rezero(
                motor[-1][1], motor[-1][2], counts, rest_loads=loads,
                rest_tendon_force_n=float(np.median(cell)) if cell else None,
            )  # fmt: skip
            self.status = "zeroed"
        except ValueError as exc:
            self.status = f"no zero for the estimates: {exc}"
        if self.status != "zeroed":
            log.warning("live view: %s", self.status)

    def on_board(self, payload: dict[str, Any], t_ns: int) -> None:
        """One ``/board/samples`` message."""
        t = self._t(t_ns)
        counts, cell = payload["photodiode_counts"], payload.get("tendon_force_n")
        if self.status is None and self._phase is not None:
            self._rest["board"].append((t, counts, cell))
        elif self.status == "zeroed":
            self.fe.update_photodiode(counts, t, cell)

    def on_motor(self, payload: dict[str, Any], t_ns: int) -> dict[str, tuple] | None:
        """One ``/motors/state`` message; returns ``{target: (value, std, valid, reason)}``
        once the front end is zeroed, else ``None``."""
        t = self._t(t_ns)
        f, e = payload["flexor_ticks"], payload["extensor_ticks"]
        fl, el = payload["flexor_load"], payload["extensor_load"]
        if self.status is None and self._phase is not None:
            self._rest["motor"].append((t, f, e, fl, el))
            return None
        if self.status != "zeroed":
            return None
        self.fe.update_motors(f, e, t, fl, el)
        return {k: tuple(v) for k, v in self.bank.step(t).items()}
