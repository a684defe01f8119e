"""Phase classifier speed: board samples labelled per second, against the board's own rate.

One Fig. 6 test case of the twin (``configs/tactile/stickslip.yaml``) labelled sample by sample
as live: ``PhaseClassifier.update`` (``rig.controllers.grasp.stickslip``) against the named
baseline of ``make tactile-report``, ``DerivativeBaseline.update`` (the |dI/dt| threshold).
Prints samples per second of each, the classifier's cost relative to the baseline and its
margin over the 200 Hz board; best round of ``--repeats``. See docs/results.md ("The phase
classifier against the board's rate").
"""

from __future__ import annotations

import argparse
import time

from pipeline.tactile.report import load_test
from rig.config import default_rig
from rig.controllers.grasp.stickslip import DerivativeBaseline, PhaseClassifier
from rig.twin.stickslip import simulate_stick_slip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    tac = default_rig().tactile
    assert tac is not None
    test, grid = load_test()
    mu = grid["indenters"]["rod"]
    rec = simulate_stick_slip(tac, test, mu["mu_static"], mu["mu_coulomb"], 2.0, seed=0)
    samples = [float(r) for r in rec.ratio]
    best = {"classifier": float("inf"), "baseline": float("inf")}
    for _ in range(args.repeats):
        for name, make in (("classifier", PhaseClassifier), ("baseline", DerivativeBaseline)):
            clf = make(tac)
            t0 = time.perf_counter()
            for v in samples:
                clf.update(v)
            best[name] = min(best[name], time.perf_counter() - t0)
    rate = {k: len(samples) / v for k, v in best.items()}
    print(f"samples: {len(samples)} ({rec.t_s[-1]:.0f} s of board data at {tac.rate_hz:.0f} Hz)")
    for k, v in rate.items():
        print(f"{k}: {v:,.0f} samples/s")
    print(f"classifier cost / baseline cost: {best['classifier'] / best['baseline']:.2f}x")
    print(f"classifier margin over the board rate: {rate['classifier'] / tac.rate_hz:,.0f}x")


if __name__ == "__main__":
    main()
