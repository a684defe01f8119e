"""Benchmark: BayesianRegularizedMLP vs scikit-learn MLPRegressor with alpha chosen by CV.

Both models fit 20,000 rows of a smooth 3-input function (sum of sines plus Gaussian noise,
sigma = 0.1) and are scored on 5,000 held-out rows, against both the noisy targets and the
noise-free function. Bayesian regularisation picks its weight decay from the evidence in a
single fit, whereas MLPRegressor needs GridSearchCV over ``alpha`` (5 values x 3 folds, plus
the refit), which is the cost being compared.

Both contenders run single-threaded by default (torch intra-op threads and numpy BLAS via
threadpoolctl): the benchmark machine is shared, and oversubscribed OpenMP threads made
timings swing by up to 7x (BR 4.8 s on 1 thread vs 35.8 s on 2 in one
measurement). Use ``--threads`` to change that.

Wall-clock and process CPU time are both printed; on a shared machine the CPU-time ratio is
the steadier number.

Run from the repository root (so ``pipeline`` is importable)::

    python -m benchmarks.bench_brnn [--rows 20000] [--epochs 100] [--restarts 2]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.model_selection import GridSearchCV
from sklearn.neural_network import MLPRegressor
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from threadpoolctl import threadpool_limits

from pipeline.brnn import BayesianRegularizedMLP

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


if __name__ == "__main__":
    main()
