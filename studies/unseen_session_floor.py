"""How far below the geometry can a learned model go on an unseen twin session? (issue 6)

The default data set has four sessions; this study asks what more sessions would buy. It makes
``--sessions`` twin sessions (mixed protocol, seeds 1..N, processed rows straight from the twin's
devices, no rendering: ``tests/pipeline/twin_dataset.py``) and scores, on the unseen sessions
1-4, the total angle against the truth of:

* the nominal tendon kinematics and the same with the tendon stretch taken out (no learning);
* fibercal's correction network (its angle inputs, with and without the intensity ratio) on top
  of the stretch prior, trained on the other three of sessions 1-4 (the seed's protocol) or on
  sessions 5..N (a population of unseen geometries), at correction weights 0, 0.5 and 1.

    python studies/unseen_session_floor.py --sessions 24      # about 2 minutes on 2 cores
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "pipeline")]

from pipeline.brnn import BayesianRegularizedMLP  # noqa: E402
from rig.features import KinematicPrior  # noqa: E402

TEST = (1, 2, 3, 4)
ANGLE_INPUTS = ["flexor_mm", "extensor_mm", "direction", "flexor_load", "extensor_load",
                "flexor_stretch_mm", "extensor_stretch_mm"]  # fmt: skip


def _session(seed: int) -> pd.DataFrame:
    from twin_dataset import twin_session

    return twin_session(seed, "mixed")


def _rms(e: list[np.ndarray]) -> float:
    return float(np.sqrt(np.mean(np.concatenate(e) ** 2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=24)
    ap.add_argument("--epochs", type=int, default=200)
    args = ap.parse_args()
    dfs = Parallel(n_jobs=2)(delayed(_session)(s) for s in range(1, args.sessions + 1))
    df = pd.concat(dfs, ignore_index=True)
    df = df[df["label_ok"]].reset_index(drop=True)
    plain, stretch = (
        KinematicPrior("theta_total_deg"),
        KinematicPrior("theta_total_deg", stretch=True),
    )
    df["plain"] = plain(df["flexor_mm"], df["extensor_mm"])
    df["prior"] = stretch(*(df[c] for c in stretch.inputs))
    sess = df["session"].to_numpy()
    truth = df["true_theta_total_deg"].to_numpy()
    test = [f"twin-s{i}" for i in TEST]
    print(f"unseen sessions {', '.join(test)}; total angle RMSE vs truth, deg")
    for name in ("plain", "prior"):
        print(f"  {name:46s} {_rms([(df[name] - truth)[sess == s] for s in test]):.2f}")
    pools = {
        "3 of sessions 1-4 (the seed's protocol)": None,
        f"sessions 5-{args.sessions} ({args.sessions - 4} geometries)": "population",
    }
    for inputs in (ANGLE_INPUTS, [*ANGLE_INPUTS, "intensity_ratio"]):
        for pool_name, pool in pools.items():
            errs: dict[float, list[np.ndarray]] = {0.0: [], 0.5: [], 1.0: []}
            for s in test:
                train = (
                    [t for t in test if t != s] if pool is None else sorted(set(sess) - set(test))
                )
                tr = np.flatnonzero(np.isin(sess, train))[::3]
                te = np.flatnonzero(sess == s)
                X, y = df[inputs].to_numpy(), df["theta_total_deg"].to_numpy() - df["prior"]
                net = BayesianRegularizedMLP(
                    hidden_units=8, n_restarts=2, epochs=args.epochs, random_state=0
                ).fit(X[tr], y.to_numpy()[tr])
                corr = net.predict(X[te])
                for w in errs:
                    errs[w].append(df["prior"].to_numpy()[te] + w * corr - truth[te])
            label = f"{'+intensity ' if len(inputs) > len(ANGLE_INPUTS) else ''}on {pool_name}"
            print(f"  prior + w * net {label:30s} " + "  ".join(
                f"w={w:g}: {_rms(e):.2f}" for w, e in errs.items()))  # fmt: skip


if __name__ == "__main__":
    main()
