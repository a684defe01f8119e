"""Benchmark: the live estimator's single-call latency and array throughput.

One exported artifact (15 hidden units, the seed's three inputs, trained on twin-like rows) is
evaluated three ways, in the same run and on the same inputs, each returning mean and std:

* ``LiveEstimator.estimate`` (numpy; the scalar path for floats, validity checks included),
* **torch eager**: a ``torch.nn.Module`` built from the same parameters computing mean and
  MacKay std with the same formulas (float64, one thread, ``no_grad``), the named baseline,
* **onnxruntime** on the artifact's ``model.onnx`` (one thread).

Single calls take three Python floats and return floats (tensor/array creation is part of the
call). Latencies are per call (``perf_counter_ns``), in rounds that alternate the contenders so
a load change on the shared machine hits all of them; median and p99 over every call. The
thread CPU time per call (mean, timer calls included) is printed too: on a busy machine it
leaves out the time the process waited for a core, which wall-clock latencies include.

Run from the repository root::

    python benchmarks/bench_estimator.py [--calls 20000] [--rows 100000] [--rounds 5]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import onnxruntime as ort
import torch

from pipeline import export
from pipeline.config import compose
from rig.estimator import LiveEstimator
from tests.pipeline.run_fixture import make_run


class TorchBRNN(torch.nn.Module):
    """The exported network in torch: mapminmax, tanh layer, linear output, MacKay std."""

    def __init__(self, p: dict) -> None:
        super().__init__()
        t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))  # noqa: E731
        self.x_min, self.x_range = t(p["x_min"]), t(p["x_max"] - p["x_min"])
        self.hidden = torch.nn.Linear(len(p["x_min"]), int(p["hidden_units"])).double()
        self.out = torch.nn.Linear(int(p["hidden_units"]), 1).double()
        with torch.no_grad():
            self.hidden.weight.copy_(t(p["W1"][0]))
            self.hidden.bias.copy_(t(p["b1"][0]))
            self.out.weight.copy_(t(p["W2"][0])[None, :])
            self.out.bias.copy_(t(p["b2"]))
        self.cov = t(p["covariance"][0])
        self.noise_var = 0.5 / float(p["beta"][0])
        self.y_min = float(p["y_min"][0])
        self.half = 0.5 * (float(p["y_max"][0]) - self.y_min)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        xs = 2.0 * (x - self.x_min) / self.x_range - 1.0
        act = torch.tanh(self.hidden(xs))
        out = self.out(act)[:, 0]
        delta = self.out.weight[0] * (1.0 - act * act)
        n = x.shape[0]
        grad = torch.cat(
            [(delta[:, :, None] * xs[:, None, :]).reshape(n, -1), delta, act, torch.ones(n, 1)],
            dim=1,
        )
        var = self.noise_var + ((grad @ self.cov) * grad).sum(dim=1)
        return (out + 1.0) * self.half + self.y_min, torch.sqrt(var) * self.half


def build(tmp: Path) -> tuple[LiveEstimator, TorchBRNN, ort.InferenceSession, np.ndarray]:
    fx = make_run(tmp, hidden_units=15, epochs=60, n_rows=400)
    path = export.run(compose(fx.overrides()))["models"][0]["path"]
    est = LiveEstimator.load(path)
    model = TorchBRNN(est.artifact.params).eval()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(
        str(Path(path) / "model.onnx"), opts, providers=["CPUExecutionProvider"]
    )
    lo, hi = est.artifact.train_min, est.artifact.train_max
    x = np.random.default_rng(0).uniform(lo, hi, size=(4096, len(lo)))
    return est, model, sess, x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=20000, help="single calls per contender")
    ap.add_argument("--rows", type=int, default=100000, help="rows for the array throughput")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        est, model, sess, x = build(Path(tmp))
        rows = [tuple(float(v) for v in r) for r in x]

        def numpy_call(f: float, e: float, r: float) -> tuple[float, float]:
            res = est.estimate(f, e, r)
            return res.value, res.std

        def torch_call(f: float, e: float, r: float) -> tuple[float, float]:
            with torch.no_grad():
                m, s = model(torch.tensor([[f, e, r]], dtype=torch.float64))
            return float(m[0]), float(s[0])

        def ort_call(f: float, e: float, r: float) -> tuple[float, float]:
            m, s = sess.run(None, {"x": np.array([[f, e, r]])})
            return float(m[0]), float(s[0])

        contenders = {
            "LiveEstimator": numpy_call,
            "torch eager": torch_call,
            "onnxruntime": ort_call,
        }
        for fn in contenders.values():  # agree before timing anything
            a, b = fn(*rows[0]), numpy_call(*rows[0])
            assert abs(a[0] - b[0]) < 1e-9 and abs(a[1] - b[1]) < 1e-9, (a, b)
        times: dict[str, list[int]] = {k: [] for k in contenders}
        cpu_ns: dict[str, int] = dict.fromkeys(contenders, 0)
        per_round = max(1, args.calls // args.rounds)
        clock = time.perf_counter_ns
        for _ in range(args.rounds):
            for name, fn in contenders.items():
                out = times[name]
                cpu0 = time.thread_time_ns()
                for i in range(per_round):
                    f, e, r = rows[i % len(rows)]
                    t0 = clock()
                    fn(f, e, r)
                    out.append(clock() - t0)
                cpu_ns[name] += time.thread_time_ns() - cpu0
        print(
            f"single call ({per_round * args.rounds} calls each, {args.rounds} alternating rounds):"
        )
        med = {k: float(np.median(v)) / 1e3 for k, v in times.items()}
        for name, v in times.items():
            print(
                f"  {name:<14} median {med[name]:7.2f} us   "
                f"p99 {np.percentile(v, 99) / 1e3:7.2f} us   "
                f"CPU {cpu_ns[name] / len(v) / 1e3:7.2f} us/call (timer included)"
            )
        base = med["torch eager"]
        print(
            f"  LiveEstimator is {base / med['LiveEstimator']:.1f}x faster than torch eager "
            f"(target >= 10x), {med['onnxruntime'] / med['LiveEstimator']:.1f}x faster than "
            f"onnxruntime; target median < 10 us: "
            f"{'met' if med['LiveEstimator'] < 10 else 'MISSED'}"
        )

        big = np.random.default_rng(1).uniform(
            est.artifact.train_min, est.artifact.train_max, size=(args.rows, len(est.inputs))
        )
        cols = [big[:, j].copy() for j in range(big.shape[1])]
        tput = {}
        for name, fn in {
            "LiveEstimator": lambda: est.estimate(*cols),
            "torch eager": lambda: model(torch.from_numpy(big)),
            "onnxruntime": lambda: sess.run(None, {"x": big}),
        }.items():
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                with torch.no_grad():
                    fn()
                best = min(best, time.perf_counter() - t0)
            tput[name] = args.rows / best
        print(f"array throughput ({args.rows} rows, best of 3):")
        for name, rate in tput.items():
            print(
                f"  {name:<14} {rate / 1e6:6.2f} M rows/s  "
                f"({rate / tput['torch eager']:.2f}x torch eager)"
            )


if __name__ == "__main__":
    main()
