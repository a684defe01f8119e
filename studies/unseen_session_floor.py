"""How far below the geometry can a learned model go on an unseen twin session?

On ``--sessions`` twin sessions made without rendering, scores the total angle on the unseen
sessions 1-4 against the truth: the tendon kinematics with and without the stretch, where the
stretch prior's error comes from, and fibercal's correction network trained on the other three
sessions or on sessions 5..N, at correction weights 0, 0.5 and 1 (``make study-unseen``). See
docs/pipeline.md and docs/session_calibration.md.

    python studies/unseen_session_floor.py --sessions 24
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from pipeline.train.brnn import BayesianRegularizedMLP
from rig.features import KinematicPrior
from rig.kinematics import kinematic_inverse_tables

ROOT = Path(__file__).resolve().parents[1]

TEST = (1, 2, 3, 4)
ANGLE_INPUTS = ["flexor_mm", "extensor_mm", "direction", "flexor_load", "extensor_load",
                "flexor_stretch_mm", "extensor_stretch_mm"]  # fmt: skip


def _session(seed: int, overrides: tuple[str, ...] = ()) -> pd.DataFrame:
    from pipeline.dataset.twin import twin_session

    return twin_session(seed, "mixed", overrides=list(overrides))


#: Twin switches for "where does the prior's error come from" (the draws stay the same: each
#: spread is a factor on a normal draw that is made whatever the factor).
SWITCHES = {
    "as calibrated": (),
    "no moment-arm spread": ("rig.twin.finger.geometry_jitter_frac=0",),
    "no joint-stiffness spread": ("rig.twin.finger.stiffness_jitter_frac=0",),
    "neither": (
        "rig.twin.finger.geometry_jitter_frac=0",
        "rig.twin.finger.stiffness_jitter_frac=0",
    ),
}


def _prior_error_sources(prior: KinematicPrior, calibrated: list[pd.DataFrame]) -> None:
    """The stretch prior's RMSE on sessions 1-4 (``calibrated``, already made) and on the same
    sessions made again with the session spreads switched off."""
    print("where the stretch prior's error on sessions 1-4 comes from (vs truth, deg)")
    for name, overrides in SWITCHES.items():
        dfs = (
            Parallel(n_jobs=2)(delayed(_session)(s, overrides) for s in TEST)
            if overrides
            else calibrated
        )
        e = [prior(*(d[c] for c in prior.inputs)) - d["true_theta_total_deg"] for d in dfs]
        print(f"  {name:46s} {_rms([np.asarray(x) for x in e]):.2f}")


def _session_level_correlations(df: pd.DataFrame) -> None:
    """Does any reading of a whole session predict its prior's scale error? (Pearson r.)"""
    grid, flexor_tab, extensor_tab = kinematic_inverse_tables()
    rows = []
    for _, d in df.groupby("session"):
        sweep = d["phase"].str.startswith("sweep").to_numpy()
        rest = d["phase"].str.startswith("rest").to_numpy()
        p, y = d["prior"].to_numpy(), d["true_theta_total_deg"].to_numpy()

        def slope(x: str, z: str, d: pd.DataFrame = d, sweep: np.ndarray = sweep) -> float:
            return float(np.polyfit(d[x].to_numpy()[sweep], d[z].to_numpy()[sweep], 1)[0])

        # Each tendon's own total-angle estimate, stretch taken out: do they disagree?
        tf = np.interp(d["flexor_mm"] - d["flexor_stretch_mm"], flexor_tab, grid)
        te = np.interp(d["extensor_mm"] + d["extensor_stretch_mm"], extensor_tab, grid)
        rows.append({
            "scale error": float(np.sum(p * (y - p)) / np.sum(p * p)),
            "intensity loss per prior deg": slope("prior", "intensity_ratio"),
            "flexor load per mm": slope("flexor_mm", "flexor_load"),
            "extensor load per mm": slope("extensor_mm", "extensor_load"),
            "rest flexor load": float(d.loc[rest, "flexor_load"].mean()),
            "flexor-extensor disagreement": float(np.mean((tf - te)[sweep])),
        })  # fmt: skip
    r = pd.DataFrame(rows)
    sd = r["scale error"].std()
    print(f"per-session scale error of the stretch prior over {len(r)} sessions: sd {sd:.3f}")
    for col in r.columns[1:]:
        print(f"  r with {col:40s} {r['scale error'].corr(r[col]):+.2f}")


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
    _prior_error_sources(stretch, [dfs[s - 1] for s in TEST])
    _session_level_correlations(df)
    pools = {
        "3 of sessions 1-4 (the thesis's protocol)": None,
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
