"""Benchmark: the shipped estimator's call latency, one target and every target, against torch
eager (the named baseline) and onnxruntime doing the same work.

On the artifacts ``make all`` exports, on rows inside every training range, one thread each, in
alternating rounds: ``LiveEstimator.estimate`` on ``theta_total_deg`` and ``theta_mcp_deg``,
``bank.estimate`` and ``bank.step`` on all five, the calibrated bank (``--session``), and the
same artifacts on the numpy pass; the baselines' numbers are checked equal before timing.
Targets: median <= 10 us for one target, <= 20 us for all five. See docs/results.md.

    python benchmarks/bench_estimator.py [--models models] [--calls 20000] [--session <s>]
"""

from __future__ import annotations

import argparse
import math
import operator
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

import rig.estimator.mlp
from rig.estimator import Estimate, EstimatorBank, LiveEstimator, load_all
from rig.estimator.artifact import calibrated_sessions
from rig.estimator.mlp import BlockMLP, StackedMLP, native_evaluate
from rig.estimator.scalar_path import FAST_TYPES, ScalarPrior, picker
from rig.kinematics import ticks_from_mm

ONE = "theta_total_deg"


def _t(a: object) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=np.float64))


def _interp(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """np.interp in torch (clamped at both ends)."""
    i = torch.searchsorted(xp, x.contiguous()).clamp(1, xp.shape[0] - 1)
    x0, x1, f0, f1 = xp[i - 1], xp[i], fp[i - 1], fp[i]
    return f0 + ((x - x0) / (x1 - x0)).clamp(0.0, 1.0) * (f1 - f0)


class TorchTarget(torch.nn.Module):
    """One exported target in torch: the network, its std, the prior and the session shift."""

    def __init__(self, est: LiveEstimator) -> None:
        super().__init__()
        p = est.artifact.params
        self.x_min, self.x_range = _t(p["x_min"]), _t(p["x_max"] - p["x_min"])
        h = int(p["hidden_units"])
        self.hidden = torch.nn.Linear(len(p["x_min"]), h).double()
        self.out = torch.nn.Linear(h, 1).double()
        with torch.no_grad():
            self.hidden.weight.copy_(_t(p["W1"][0]))
            self.hidden.bias.copy_(_t(p["b1"][0]))
            self.out.weight.copy_(_t(p["W2"][0])[None, :])
            self.out.bias.copy_(_t(p["b2"]))
        self.cov = _t(p["covariance"][0])
        self.noise_var = 0.5 / float(p["beta"][0])
        self.y_min = float(p["y_min"][0])
        self.half = 0.5 * (float(p["y_max"][0]) - self.y_min)
        self.weight = est.correction_weight if est.prior is not None else 1.0
        # The session curve's interval (est.interval) is applied after the network, in numpy,
        # by every contender alike (with_interval); without one, the constant shift.
        fitted = est.calibration is not None or est.interval is not None
        self.shift_var = 0.0 if fitted else est.session_shift_std**2
        self.prior = est.prior
        if est.prior is not None:
            grid, f_tab, e_tab = (_t(a) for a in est.prior._tables)
            self.grid, self.f_tab, self.e_tab = grid, f_tab, e_tab
            pos = {n: i for i, n in enumerate(est.inputs)}
            self.prior_cols = [pos[n] for n in est.prior.inputs]
            spread = est.prior._spread
            self.w = _t(spread.weights)
            self.lo, self.hi = _t(spread.lo), _t(spread.hi)
            self.joint = est.prior._joint

    def _spread(self, total: torch.Tensor) -> torch.Tensor:
        """rig.kinematics.joint_angles_from_total in torch ops."""
        target = total.clamp(float(self.lo.sum()), float(self.hi.sum()))[:, None]
        angles = self.lo.expand(total.shape[0], 3).clone()
        free = torch.ones_like(angles, dtype=torch.bool)
        for _ in range(3):
            remaining = target - angles.sum(dim=1, keepdim=True)
            share = torch.where(free, self.w, torch.zeros_like(self.w))
            share = share / share.sum(dim=1, keepdim=True)
            proposal = angles + share * remaining
            over = proposal > self.hi
            angles = torch.where(over, self.hi, proposal)
            free = free & ~over
            if not bool(over.any()):
                break
        return angles

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        xs = 2.0 * (x - self.x_min) / self.x_range - 1.0
        act = torch.tanh(self.hidden(xs))
        net = (self.out(act)[:, 0] + 1.0) * self.half + self.y_min
        delta = self.out.weight[0] * (1.0 - act * act)
        n = x.shape[0]
        grad = torch.cat(
            [(delta[:, :, None] * xs[:, None, :]).reshape(n, -1), delta, act, torch.ones(n, 1)],
            dim=1,
        )
        std = torch.sqrt(self.noise_var + ((grad @ self.cov) * grad).sum(dim=1)) * self.half
        std = torch.sqrt((self.weight * std) ** 2 + self.shift_var)
        if self.prior is None:
            return net, std
        c = self.prior_cols
        flexor, extensor = x[:, c[0]], x[:, c[1]]
        if len(c) == 4:  # the stretch prior: each travel less its tendon's stretch
            flexor, extensor = flexor - x[:, c[2]], extensor + x[:, c[3]]
        total = 0.5 * (
            _interp(flexor, self.f_tab, self.grid) + _interp(extensor, self.e_tab, self.grid)
        )
        base = total if self.joint is None else self._spread(total)[:, self.joint]
        return base + self.weight * net, std


def with_interval(
    est: LiveEstimator, value: float, std: float, feats: dict[str, float]
) -> tuple[float, float]:
    """``(value, std)`` through the artifact's session interval, as the estimator applies it."""
    fit = est.calibration if est.calibration is not None else est.interval
    if fit is None:
        return value, std
    return fit.apply(value, std, feats.get("direction", 0.0))


def onnx_target(est: LiveEstimator) -> Callable[[dict[str, float]], tuple[float, float]]:
    """The artifact's ONNX graph for the network, the prior and the shift in Python."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(
        str(est.artifact.path / "model.onnx"), opts, providers=["CPUExecutionProvider"]
    )
    names, prior = est.inputs, est.prior
    w = est.correction_weight if prior is not None else 1.0
    fitted = est.calibration is not None or est.interval is not None
    shift_var = 0.0 if fitted else est.session_shift_std**2

    def call(feats: dict[str, float]) -> tuple[float, float]:
        m, s = sess.run(None, {"x": np.array([[feats[n] for n in names]])})
        base = 0.0 if prior is None else prior.scalar(*(feats[n] for n in prior.inputs))
        value, std = base + w * float(m[0]), math.sqrt((w * float(s[0])) ** 2 + shift_var)
        return with_interval(est, value, std, feats)

    return call


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="models", help="the exported models (make all)")
    ap.add_argument("--calls", type=int, default=20000, help="calls per contender")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument(
        "--session",
        default=None,
        help="the session whose calibrated bank is timed (default: one calibrated for every "
        "target, if any)",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    try:
        bank = load_all(args.models)
    except Exception as exc:
        sys.exit(f"bench_estimator: {exc}; run `make all` first to export the shipped models")
    bank_cal = calibrated_bank(args.models, bank, args.session)
    one = bank[ONE] if ONE in bank.targets else bank[bank.targets[0]]
    # A target whose network reaches the estimate (a prior's weight above 0, or no prior).
    with_net = [bank[t] for t in bank if bank[t]._use_network]
    net_one = next((e for e in with_net if e.prior is not None), with_net[0] if with_net else None)
    if rig.estimator.mlp.NATIVE is None:
        print(
            "note: rig.estimator._native is not built (pip install -e .): the numpy pass ships here"
        )
    # The same artifacts on the numpy network pass (an install without a compiler).
    native, rig.estimator.mlp.NATIVE = rig.estimator.mlp.NATIVE, None
    bank_numpy = load_all(args.models)
    rig.estimator.mlp.NATIVE = native
    net_numpy = bank_numpy[net_one.target] if net_one is not None else None
    print(f"artifacts: {bank!r}")

    # Inputs inside every target's training range (the in-range loop, where the targets apply).
    lo = {n: -math.inf for n in bank.inputs}
    hi = {n: math.inf for n in bank.inputs}
    for t in bank:
        a = bank[t].artifact
        for n, a_lo, a_hi in zip(a.inputs, a.train_min, a.train_max, strict=True):
            lo[n], hi[n] = max(lo[n], float(a_lo)), min(hi[n], float(a_hi))
    rng = np.random.default_rng(0)
    rows = [{n: float(rng.uniform(lo[n], hi[n])) for n in bank.inputs} for _ in range(4096)]
    # The in-range loop: rows every target (and, calibrated, every calibrated target) calls
    # valid; a corner of the input box can put an estimate beyond the training labels.
    banks = [bank] if bank_cal is None else [bank, bank_cal]
    rows = [f for f in rows if all(e.valid for b in banks for e in b.estimate(**f).values())]
    if not rows:
        sys.exit("bench_estimator: no input inside every target's ranges")

    torch_mods = {t: TorchTarget(bank[t]).eval() for t in bank}
    onnx_calls = {t: onnx_target(bank[t]) for t in bank}
    cols = {t: [bank.inputs.index(n) for n in bank[t].inputs] for t in bank}
    names = bank.inputs

    def one_live(f: dict[str, float]) -> object:
        return one.estimate(**f)  # flexor_mm, extensor_mm by keyword, intensity_ratio unused

    def one_torch(f: dict[str, float]) -> object:
        with torch.no_grad():
            m, s = torch_mods[one.target](
                torch.tensor([[f[n] for n in one.inputs]], dtype=torch.float64)
            )
        return with_interval(one, float(m[0]), float(s[0]), f)

    def one_onnx(f: dict[str, float]) -> object:
        return onnx_calls[one.target](f)

    def net_live(f: dict[str, float]) -> object:
        return net_one.estimate(**f)  # type: ignore[union-attr]

    def net_numpy_pass(f: dict[str, float]) -> object:
        return net_numpy.estimate(**f)  # type: ignore[union-attr]

    def net_torch(f: dict[str, float]) -> object:
        with torch.no_grad():
            m, s = torch_mods[net_one.target](  # type: ignore[union-attr]
                torch.tensor([[f[n] for n in net_one.inputs]], dtype=torch.float64)  # type: ignore[union-attr]
            )
        return with_interval(net_one, float(m[0]), float(s[0]), f)  # type: ignore[arg-type]

    def net_onnx(f: dict[str, float]) -> object:
        return onnx_calls[net_one.target](f)  # type: ignore[union-attr]

    def all_bank(f: dict[str, float]) -> object:
        return bank.estimate(**f)

    def all_numpy_pass(f: dict[str, float]) -> object:
        return bank_numpy.estimate(**f)

    def all_five_calls(f: dict[str, float]) -> object:
        return {t: bank[t].estimate(**f) for t in bank}

    def all_torch(f: dict[str, float]) -> object:
        with torch.no_grad():
            x = torch.tensor([[f[n] for n in names]], dtype=torch.float64)
            out = {}
            for t, mod in torch_mods.items():
                m, s = mod(x[:, cols[t]])
                out[t] = with_interval(bank[t], float(m[0]), float(s[0]), f)
        return out

    def all_onnx(f: dict[str, float]) -> object:
        return {t: call(f) for t, call in onnx_calls.items()}

    if bank_cal is not None:
        torch_cal = {t: TorchTarget(bank_cal[t]).eval() for t in bank_cal}

        def cal_bank(f: dict[str, float]) -> object:
            return bank_cal.estimate(**f)

        def cal_torch(f: dict[str, float]) -> object:
            with torch.no_grad():
                x = torch.tensor([[f[n] for n in names]], dtype=torch.float64)
                out = {}
                for t, mod in torch_cal.items():
                    m, s = mod(x[:, cols[t]])
                    out[t] = with_interval(bank_cal[t], float(m[0]), float(s[0]), f)
            return out

    # bank.step: the raw readings of the same rows through the shared front end.
    fe = bank.front_end
    fe.rezero(0, 0, i0_counts=800.0, rest_loads=(0.0, 0.0))
    clock_s = [0.0]

    def all_step(f: dict[str, float]) -> object:
        clock_s[0] += 0.005
        fe.update_motors(
            ticks_from_mm(f["flexor_mm"]), ticks_from_mm(f["extensor_mm"]), clock_s[0], 10.0, -5.0
        )
        fe.update_photodiode(600, clock_s[0])
        return bank.step(now_s=clock_s[0])

    # Agree before timing anything (torch's interpolation rounds its own way: to 1e-9).
    f0 = {k: v for k, v in rows[0].items()}
    ref_one, ref_all = one.estimate(**f0), bank.estimate(**f0)
    for got in (one_torch(f0), one_onnx(f0)):
        assert abs(got[0] - ref_one.value) < 1e-9 and abs(got[1] - ref_one.std) < 1e-9, (
            got,
            ref_one,
        )
    assert ref_one.valid and all(e.valid for e in ref_all.values()), ref_all
    for got in (all_torch(f0), all_onnx(f0)):
        for t in bank:
            assert abs(got[t][0] - ref_all[t].value) < 1e-9, (t, got[t], ref_all[t])
            assert abs(got[t][1] - ref_all[t].std) < 1e-9, (t, got[t], ref_all[t])
    for t in bank:
        assert abs(all_five_calls(f0)[t].value - ref_all[t].value) < 1e-9
        assert abs(all_numpy_pass(f0)[t].value - ref_all[t].value) < 1e-9
        assert abs(all_numpy_pass(f0)[t].std - ref_all[t].std) < 1e-9

    groups = {
        f"one target ({one.target}, weight {_weight(one):g})": {
            "LiveEstimator": one_live,
            "torch eager": one_torch,
            "onnxruntime": one_onnx,
        },
        f"every target ({len(bank)})": {
            "bank.estimate": all_bank,
            "numpy pass": all_numpy_pass,
            "bank.step": all_step,
            f"{len(bank)} x estimate": all_five_calls,
            "torch eager": all_torch,
            "onnxruntime": all_onnx,
        },
    }
    if bank_cal is not None:
        ref_cal = bank_cal.estimate(**f0)
        got = cal_torch(f0)
        for t in bank_cal:
            assert abs(got[t][0] - ref_cal[t].value) < 1e-9, (t, got[t], ref_cal[t])
            assert abs(got[t][1] - ref_cal[t].std) < 1e-9, (t, got[t], ref_cal[t])
        session = bank_cal.versions()[bank_cal.targets[0]]["session"]
        groups[f"every target ({len(bank_cal)}) calibrated to {session}"] = {
            "calibrated bank": cal_bank,
            "base bank": all_bank,
            "torch eager": cal_torch,
        }
    if net_one is not None and net_one is not one:
        for got in (net_torch(f0), net_onnx(f0)):
            want = net_one.estimate(**f0)
            assert abs(got[0] - want.value) < 1e-9 and abs(got[1] - want.std) < 1e-9
        groups = {
            **dict(list(groups.items())[:1]),
            f"one target whose network counts ({net_one.target}, weight {_weight(net_one):g})": {
                "LiveEstimator ": net_live,
                "numpy pass": net_numpy_pass,
                "torch eager": net_torch,
                "onnxruntime": net_onnx,
            },
            **dict(list(groups.items())[1:]),
        }
    targets_us = {
        "LiveEstimator": 10.0,
        "LiveEstimator ": 10.0,
        "bank.estimate": 20.0,
        "calibrated bank": 10.0,
    }
    per_round = max(1, args.calls // args.rounds)
    bank_median_us = math.nan
    clock = time.perf_counter_ns
    for title, contenders in groups.items():
        times: dict[str, list[int]] = {k: [] for k in contenders}
        cpu_ns: dict[str, int] = dict.fromkeys(contenders, 0)
        for _ in range(args.rounds):
            for name, fn in contenders.items():
                out = times[name]
                cpu0 = time.thread_time_ns()
                for i in range(per_round):
                    f = rows[i % len(rows)]
                    t0 = clock()
                    fn(f)
                    out.append(clock() - t0)
                cpu_ns[name] += time.thread_time_ns() - cpu0
        print(f"{title}: {per_round * args.rounds} calls each, {args.rounds} alternating rounds")
        med = {k: float(np.median(v)) / 1e3 for k, v in times.items()}
        base = med["torch eager"]
        for name, v in times.items():
            print(
                f"  {name:<15} median {med[name]:7.2f} us   "
                f"p99 {np.percentile(v, 99) / 1e3:7.2f} us   "
                f"CPU {cpu_ns[name] / len(v) / 1e3:7.2f} us/call   "
                f"{base / med[name]:5.1f}x torch eager"
            )
        for name, limit in targets_us.items():
            if name in med:
                verdict = "met" if med[name] <= limit else "MISSED"
                if "onnxruntime" in med:
                    beside = f"{med['onnxruntime'] / med[name]:.1f}x faster than onnxruntime"
                else:
                    beside = f"{med[name] / med['base bank']:.2f}x the base bank's time"
                print(
                    f"  {name.strip()}: {base / med[name]:.1f}x faster than torch eager, "
                    f"{beside}; target median <= {limit:g} us: {verdict}"
                )
        if "bank.estimate" in med:
            bank_median_us = med["bank.estimate"]
    breakdown(bank, rows, bank_median_us)


def calibrated_bank(models: str, bank: EstimatorBank, session: str | None) -> EstimatorBank | None:
    """The bank of ``session``'s calibrated versions (default: the first session, by name, with
    camera labels and a version of every target), or None when there is none."""
    if session is None:
        names = [set(calibrated_sessions(Path(models) / t)) for t in bank.targets]
        common = sorted(set.intersection(*names)) if names else []
        camera = [n for n in common if n.endswith("-camera")]
        if not camera:
            print("note: no session is calibrated for every target: the calibrated bank is skipped")
            return None
        session = camera[0][: -len("-camera")]
    return load_all(models, session=session)


def _weight(est: LiveEstimator) -> float:
    """The network's weight in the estimate (1 without a prior)."""
    return est.correction_weight if est.prior is not None else 1.0


def breakdown(bank: EstimatorBank, rows: list[dict[str, float]], bank_median_us: float) -> None:
    """Each piece of the bank's scalar path (``rig.estimator.bank._bank_fast_path``) alone on the
    same rows, rebuilt here from the same objects: where the microseconds go."""
    ests = [bank[t] for t in bank.targets]
    union = bank.inputs
    pos = {n: i for i, n in enumerate(union)}
    pick = picker(union)
    lo = tuple(max(float(e._lo[e.inputs.index(n)]) for e in ests if n in e.inputs) for n in union)
    hi = tuple(min(float(e._hi[e.inputs.index(n)]) for e in ests if n in e.inputs) for n in union)
    nets = [e for e in ests if e._use_network]
    columns = [[pos[n] for n in e.inputs] for e in nets]
    native = native_evaluate([e._k for e in nets], columns, len(union)) if nets else None
    layout = BlockMLP if len(nets) <= 2 else StackedMLP
    stack = layout([e._k for e in nets], columns, len(union)) if nets else None
    priors = {}
    for e in ests:
        if e.prior is not None:
            p = ScalarPrior(e.prior, [pos[n] for n in e.prior.inputs])
            priors.setdefault(p.key, p)
    spread = next((p.spread for p in priors.values()), None)
    le, issuper = operator.le, FAST_TYPES.issuperset
    values = [pick(f) for f in rows]

    def call(*, age_s: object = None, **features: object) -> None:
        return None

    def checks(v: tuple) -> bool:
        return issuper(map(type, v)) and all(map(le, lo + v, v + hi))

    pack_into, neg = struct.Struct(f"{2 * len(union) + 1}d").pack_into, operator.neg

    def numpy_pass(v: tuple) -> None:
        pack_into(stack.zz, 0, *v, 1.0, *map(neg, v))  # type: ignore[union-attr]
        stack.evaluate()  # type: ignore[union-attr]

    def prior(v: tuple) -> None:
        for p in priors.values():
            total = p.total(v)
            if spread is not None:
                spread(total)

    def finish(v: tuple) -> None:
        # The bank's per-target step (rig.estimator.bank._bank_fast_path) on fixed numbers.
        result = {}
        for e in ests:
            adjusted, weight, shift_var, fit = e._final  # type: ignore[misc]
            value, std = 1.0, 0.5
            if adjusted:
                value = 30.0 + weight * value
                if weight != 1.0:
                    std = weight * std
                std = math.sqrt(std * std + shift_var)
                if fit is not None:
                    value, std = fit(value, std, 1.0)
            result[e.target] = tuple.__new__(Estimate, (value, std, True, ""))

    pieces = {
        "the call, features by keyword": lambda i: call(**rows[i]),
        "pick the inputs by name": lambda i: pick(rows[i]),
        "check types and training ranges": lambda i: checks(values[i]),
    }
    # Python's pieces: the shipped path without the extension, or for reference beside it.
    python_pieces = {
        f"prior: {len(priors)} interpolation(s), joint spread": lambda i: prior(values[i]),
        f"{len(ests)} targets: weight, shift, result": lambda i: finish(values[i]),
    }
    compiled = getattr(bank.estimate, "finish_state", None)
    reference: dict[str, Callable[[int], object]] = {}
    if native is not None and compiled is not None:
        bank.estimate(**rows[0])  # makes the bank's compiled last step
        get_final = operator.attrgetter("_final")
        last_step = compiled[1]
        nets_out = [native(v) for v in values]
        pieces[f"{len(nets)} networks, one compiled pass"] = lambda i: native(values[i])
        pieces["the estimators' adapt() check"] = lambda i: tuple(map(get_final, ests))
        pieces[f"priors and {len(ests)} targets' last step, compiled"] = lambda i: last_step(
            values[i], nets_out[i], rows[i].get("direction", 0.0)
        )
        if stack is not None:
            reference[f"the numpy {layout.__name__} pass"] = lambda i: numpy_pass(values[i])
        reference.update(python_pieces)
    else:
        if stack is not None:
            pieces[f"{len(nets)} networks, numpy {layout.__name__} pass"] = lambda i: numpy_pass(
                values[i]
            )
        pieces.update(python_pieces)
    clock = time.perf_counter_ns

    def median_us(fn: Callable[[int], object]) -> float:
        times = []
        for i in range(20000):
            j = i % len(rows)
            t0 = clock()
            fn(j)
            times.append(clock() - t0)
        return float(np.median(times)) / 1e3

    print(f"where the bank's {bank_median_us:.2f} us go (each piece alone, median):")
    total = 0.0
    for name, fn in pieces.items():
        us = median_us(fn)
        total += us
        print(f"  {name:<42} {us:6.2f} us")
    print(f"  {'sum of the pieces':<42} {total:6.2f} us")
    if reference:
        print("  without the extension, for reference:")
        for name, fn in reference.items():
            print(f"  {name:<42} {median_us(fn):6.2f} us")


if __name__ == "__main__":
    main()
