"""Benchmark: trainbr per restart against a plain numpy Levenberg-Marquardt
(``benchmarks/lm_reference.py``, the named baseline), and BayesianRegularizedMLP against
scikit-learn's MLPRegressor with ``alpha`` chosen by GridSearchCV.

Both trainbr implementations start from the same weights and must end at the same training
RMSE (1e-6 relative) before the CPU-time ratio (target >= 3x) and the per-epoch study are
printed. Single-threaded unless ``--threads``. See docs/results.md ("trainbr per restart
against a plain numpy Levenberg-Marquardt").

    python -m benchmarks.bench_brnn [--rows 20000] [--epochs 100] [--restarts 2] [--rounds 2]
"""

from __future__ import annotations

import argparse
import math
import time
import warnings
from collections.abc import Callable

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.model_selection import GridSearchCV
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from threadpoolctl import threadpool_limits

from pipeline.train.brnn import BayesianRegularizedMLP, nguyen_widrow_init, train_br_batch

try:  # run as ``python -m benchmarks.bench_brnn`` or ``python benchmarks/bench_brnn.py``
    from benchmarks import lm_reference
except ImportError:
    import lm_reference  # type: ignore[no-redef]

train_lm_reference = lm_reference.train_lm_reference

NOISE = 0.1


def target_function(x: np.ndarray) -> np.ndarray:
    """Smooth 3-input test function."""
    return np.sin(x[:, 0]) + np.sin(1.5 * x[:, 1]) + 0.5 * np.sin(2.0 * x[:, 2])


def make_data(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Uniform inputs on [-2, 2]^3 and noisy targets."""
    x = rng.uniform(-2.0, 2.0, size=(n, 3))
    return x, target_function(x) + NOISE * rng.normal(size=n)


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    """Root-mean-square difference."""
    return float(np.sqrt(np.mean((a - b) ** 2)))


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and print timings and test RMSEs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=20_000)
    parser.add_argument("--hidden", type=int, default=15)
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--restarts", type=int, default=2)
    parser.add_argument("--mlp-max-iter", type=int, default=500)
    parser.add_argument("--mlp-solver", default="lbfgs", choices=["lbfgs", "adam"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=2, help="per-restart timing rounds")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    x_train, y_train = make_data(args.rows, rng)
    x_test, y_test = make_data(5_000, rng)
    clean_test = target_function(x_test)
    alphas = [1e-5, 1e-4, 1e-3, 1e-2, 1e-1]

    # BR's torch threads via n_threads (scoped to fit/predict); numpy BLAS via threadpoolctl.
    with threadpool_limits(args.threads):
        br = BayesianRegularizedMLP(
            hidden_units=args.hidden,
            n_restarts=args.restarts,
            epochs=args.epochs,
            random_state=args.seed,
            n_threads=args.threads,
        )
        start, cpu = time.perf_counter(), time.process_time()
        br.fit(x_train, y_train)
        t_br, c_br = time.perf_counter() - start, time.process_time() - cpu
        pred_br = br.predict(x_test)

        mlp = make_pipeline(
            StandardScaler(),
            MLPRegressor(
                hidden_layer_sizes=(args.hidden,),
                activation="tanh",
                solver=args.mlp_solver,
                max_iter=args.mlp_max_iter,
                random_state=args.seed,
            ),
        )
        search = GridSearchCV(
            mlp,
            {"mlpregressor__alpha": alphas},
            cv=3,
            scoring="neg_root_mean_squared_error",
            n_jobs=1,
        )
        start, cpu = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            # lbfgs hitting max_iter is expected at this budget; reported below.
            warnings.simplefilter("ignore", ConvergenceWarning)
            search.fit(x_train, y_train)
        t_mlp, c_mlp = time.perf_counter() - start, time.process_time() - cpu
        pred_mlp = search.predict(x_test)

    best_mlp = search.best_estimator_[-1]
    print(f"data: {args.rows} train rows, 5000 test rows, 3 inputs, noise sigma={NOISE}")
    print(f"threads: {args.threads} (torch and BLAS)")
    print(
        f"BR  : hidden={args.hidden} restarts={args.restarts} epochs<={args.epochs} "
        f"fit {t_br:6.1f} s wall {c_br:6.1f} s CPU | "
        f"epochs used {[r['epochs'] for r in br.restarts_]} "
        f"stop {br.stop_reason_} | gamma {br.gamma_:.1f}/{br.n_parameters_} | "
        f"noise std est {np.sqrt(0.5 / br.beta_) * 0.5 * (br.y_max_ - br.y_min_):.4f}"
    )
    print(
        f"MLP : hidden={args.hidden} tanh solver={args.mlp_solver} "
        f"max_iter={args.mlp_max_iter} GridSearchCV alpha={alphas} cv=3 "
        f"fit {t_mlp:6.1f} s wall {c_mlp:6.1f} s CPU | "
        f"best alpha {search.best_params_['mlpregressor__alpha']:g} "
        f"| refit n_iter {best_mlp.n_iter_}"
    )
    print(
        f"test RMSE vs noisy targets : BR {rmse(pred_br, y_test):.4f}  "
        f"MLP+CV {rmse(pred_mlp, y_test):.4f}  (noise floor {NOISE})"
    )
    print(
        f"test RMSE vs clean function: BR {rmse(pred_br, clean_test):.4f}  "
        f"MLP+CV {rmse(pred_mlp, clean_test):.4f}"
    )
    ratio = t_mlp / t_br
    word = "faster" if ratio >= 1 else "slower"
    shown = ratio if ratio >= 1 else 1 / ratio
    print(
        f"BR is {shown:.1f}x {word} than MLPRegressor+CV at RMSE "
        f"{rmse(pred_br, y_test):.4f} vs {rmse(pred_mlp, y_test):.4f} "
        f"(clean {rmse(pred_br, clean_test):.4f} vs {rmse(pred_mlp, clean_test):.4f}); "
        f"wall-clock ratio, CPU-time ratio {c_mlp / c_br:.1f}x"
    )

    per_restart(x_train, y_train, args)


def per_restart(x: np.ndarray, y: np.ndarray, args: argparse.Namespace) -> None:
    """trainbr per restart vs the numpy LM reference, from the same initial weights."""
    xs = 2.0 * (x - x.min(axis=0)) / np.ptp(x, axis=0) - 1.0
    ys = 2.0 * (y - y.min()) / np.ptp(y) - 1.0
    rng = np.random.RandomState(args.seed)
    theta0 = np.stack(
        [nguyen_widrow_init(x.shape[1], args.hidden, rng) for _ in range(args.restarts)]
    )
    # Rounds alternate the two contenders and the best of each is kept: on a shared machine a
    # spell of contention then slows both, not only whichever ran during it.
    t_b = c_b = t_r = c_r = math.inf
    with threadpool_limits(args.threads):
        import torch

        previous = torch.get_num_threads()
        torch.set_num_threads(args.threads)
        try:
            for _ in range(args.rounds):
                start, cpu = time.perf_counter(), time.process_time()
                batch = train_br_batch(
                    xs, np.repeat(ys[None], args.restarts, 0), theta0, args.hidden,
                    epochs=args.epochs,
                )  # fmt: skip
                t_b = min(t_b, time.perf_counter() - start)
                c_b = min(c_b, time.process_time() - cpu)
                refs, wall, cpu_s = [], 0.0, 0.0
                for th in theta0:
                    start, cpu = time.perf_counter(), time.process_time()
                    refs.append(train_lm_reference(xs, ys, th, args.hidden, epochs=args.epochs))
                    wall += time.perf_counter() - start
                    cpu_s += time.process_time() - cpu
                t_r, c_r = min(t_r, wall), min(c_r, cpu_s)
        finally:
            torch.set_num_threads(previous)
    n = len(ys)
    rmse_b = np.sqrt(batch["E_D"] / n)
    rmse_r = np.sqrt(np.array([r["E_D"] for r in refs]) / n)
    assert np.allclose(rmse_b, rmse_r, rtol=1e-6), (rmse_b, rmse_r)
    r = args.restarts
    ratio = c_r / c_b  # CPU time: steadier than wall-clock on a shared machine
    print(
        f"per restart ({n} rows, hidden={args.hidden}, {r} restarts, epochs<={args.epochs}, "
        f"best of {args.rounds} rounds, "
        f"epochs run {batch['n_iter'].tolist()} vs {[x['n_iter'] for x in refs]}): "
        f"train_br_batch {t_b / r:.2f} s wall {c_b / r:.2f} s CPU, numpy LM reference "
        f"{t_r / r:.2f} s wall {c_r / r:.2f} s CPU; scaled training RMSE "
        f"{rmse_b.round(6).tolist()} vs {rmse_r.round(6).tolist()}"
    )
    print(
        f"trainbr is {ratio:.2f}x the numpy LM reference per restart (CPU-time ratio; "
        f"wall-clock {t_r / t_b:.2f}x); target >= 3x: {'met' if ratio >= 3 else 'MISSED'}"
    )
    epochs_b, epochs_r = int(batch["n_iter"].sum()), sum(int(x["n_iter"]) for x in refs)
    epoch_study(
        xs,
        ys,
        theta0[0],
        args.hidden,
        ours_ms=1e3 * c_b / epochs_b,
        ref_ms=1e3 * c_r / epochs_r,
        trials_ours=float(batch["n_trials"].sum()) / epochs_b,
        trials_ref=sum(int(x["n_trials"]) for x in refs) / epochs_r,
        threads=args.threads,
    )


def _cpu_ms(pieces: dict[str, Callable[[], object]], rounds: int = 5, number: int = 5) -> dict:
    """Best mean CPU time in ms of each piece over ``rounds`` rounds of ``number`` calls.

    The pieces take turns within every round, so on a shared machine all of them see the same
    spells of contention.
    """
    best = dict.fromkeys(pieces, math.inf)
    for fn in pieces.values():
        fn()
    for _ in range(rounds):
        for name, fn in pieces.items():
            start = time.process_time_ns()
            for _ in range(number):
                fn()
            best[name] = min(best[name], (time.process_time_ns() - start) / number / 1e6)
    return best


def epoch_study(
    xs: np.ndarray,
    ys: np.ndarray,
    theta: np.ndarray,
    hidden: int,
    *,
    ours_ms: float,
    ref_ms: float,
    trials_ours: float,
    trials_ref: float,
    threads: int,
) -> None:
    """Per-epoch cost of one restart, piece by piece, for trainbr and the reference.

    Each piece is timed alone at the benchmark's shape and the weights ``theta`` (CPU time,
    best of 5 interleaved rounds). An epoch is one Jacobian with its normal equations, the LM
    trial steps (a solve and a forward pass each, as many per epoch as the runs above made)
    and one evidence update; the pieces' sum is set beside the epoch the runs above measured.
    The floor is ``J'J`` at this machine's float64 ``syrk`` rate; the Amdahl bound is the ratio
    trainbr would reach if everything but that product took no time.
    """
    import torch

    from pipeline.train import brnn

    n, p = len(ys), theta.size
    with threadpool_limits(threads):
        previous = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            work = brnn._TanhWorkspace(xs, ys[None], hidden)
            work.trial(0, theta)
            work.accept(0)
            jtj, jte = work.gram(0, theta)
            a_mat = 100.0 * jtj + np.eye(p)
            n_blocks = -(-n // work.block)
            blk = work.jac
            out, jac = lm_reference._forward_jacobian(theta, xs, hidden)
            e = out - ys
            jac_t = np.ascontiguousarray(jac.T)
            jac_torch = torch.from_numpy(jac)
            t = _cpu_ms(
                {
                    "ours gram": lambda: work.gram(0, theta),
                    "ours syrk": lambda: [
                        np.matmul(blk, blk.T, out=work.gram_block) for _ in range(n_blocks)
                    ],
                    "ours trial": lambda: work.trial(0, theta),
                    "solve": lambda: np.linalg.solve(a_mat, jte),
                    "ours evidence": lambda: brnn._posterior(jtj, 0.01, 100.0),
                    "ref jacobian": lambda: lm_reference._forward_jacobian(theta, xs, hidden),
                    "ref syrk": lambda: jac.T @ jac,
                    "ref jte": lambda: jac.T @ e,
                    "ref trial": lambda: lm_reference._forward(theta, xs, hidden),
                    "ref evidence": lambda: np.linalg.inv(a_mat),
                    "numpy gemm": lambda: np.matmul(jac_t, jac),
                    "torch mm": lambda: torch.mm(jac_torch.T, jac_torch),
                }
            )
        finally:
            torch.set_num_threads(previous)
    ours = {
        "J'J and J'e (syrk of [J|e]' row blocks)": t["ours syrk"],
        "Jacobian blocks from the accepted trial": t["ours gram"] - t["ours syrk"],
        "trial forwards": trials_ours * t["ours trial"],
        "solves": trials_ours * t["solve"],
        "evidence (Cholesky, inverse)": t["ours evidence"],
    }
    ref = {
        "J'J (syrk)": t["ref syrk"],
        "J'e": t["ref jte"],
        "Jacobian and forward": t["ref jacobian"],
        "trial forwards": trials_ref * t["ref trial"],
        "solves": trials_ref * t["solve"],
        "evidence (inv)": t["ref evidence"],
    }
    floor = t["ref syrk"]
    flops_syrk, flops_gemm = n * p * (p + 1), 2 * n * p * p
    print(
        f"float64 rate at J (N={n}, P={p}), {threads} thread: numpy syrk {floor:.2f} ms "
        f"({flops_syrk / floor / 1e6:.1f} GFLOP/s), numpy gemm {t['numpy gemm']:.2f} ms "
        f"({flops_gemm / t['numpy gemm'] / 1e6:.1f} GFLOP/s), torch mm {t['torch mm']:.2f} ms "
        f"({flops_gemm / t['torch mm'] / 1e6:.1f} GFLOP/s)"
    )
    sums = {}
    for name, pieces, run_ms, trials in (
        ("trainbr", ours, ours_ms, trials_ours),
        ("reference", ref, ref_ms, trials_ref),
    ):
        sums[name] = sum(pieces.values())
        parts = ", ".join(f"{k} {v:.2f}" for k, v in pieces.items())
        print(
            f"per epoch, {name} ({trials:.2f} trials/epoch), ms CPU: {parts}; sum "
            f"{sums[name]:.2f} (the runs above: {run_ms:.2f})"
        )
    print(
        f"floor: J'J at the syrk rate, {floor:.2f} ms/epoch; pieces' ratio "
        f"{sums['reference'] / sums['trainbr']:.2f}x; Amdahl bound (everything but J'J free) "
        f"{sums['reference'] / floor:.2f}x"
    )


if __name__ == "__main__":
    main()
