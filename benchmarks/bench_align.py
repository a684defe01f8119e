"""Alignment speed: board rows put on the host clock and sampled at the exposures, per second.

On synthetic streams of a long session with known true instants, fibercal's clock fit and
sampling (``pipeline.align.clocks.fit_clock``, ``pipeline.align.resample.sample_linear``)
against two baselines: a least-squares mean fit with pandas ``merge_asof`` (``asof``), and the
same in a Python loop (``loop``). Prints board rows per second, the ratios and each method's
timing error against the truth; best round of ``--repeats``. See docs/results.md ("Alignment
against a mean fit and merge_asof").
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import pandas as pd

from pipeline.align.clocks import fit_clock
from pipeline.align.resample import sample_linear

T0_NS = 1_000_000_000


def device_stream(
    rng: np.random.Generator,
    duration_s: float,
    rate_hz: float,
    drift_ppm: float,
    offset_s: float,
    units_per_s: float,
    wrap: int | None,
    extra_ns: float = 0.0,
) -> dict[str, np.ndarray]:
    """Samples of one device: its counter, host receive time and true instant."""
    rate = 1.0 + drift_ppm * 1e-6
    t_s = np.arange(0.0, duration_s, 1.0 / (rate_hz * rate))
    true_ns = T0_NS + t_s * 1e9
    device = np.floor((offset_s + t_s * rate) * units_per_s).astype(np.int64)
    if wrap:
        device %= wrap
    latency_ms = 0.1 + np.minimum(rng.gamma(2.0, 0.25, t_s.size), 2.9)
    stall = (t_s % 60.0) < 0.3  # the host stalls 0.3 s a minute: 20 ms late
    host = true_ns + extra_ns + latency_ms * 1e6 + np.where(stall, 20e6, 0.0)
    host = np.maximum.accumulate(np.round(host)).astype(np.int64)
    return {"device": device, "host": host, "true": true_ns, "t_s": t_s}


def make_session(duration_s: float, seed: int = 0) -> dict[str, dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    board = device_stream(rng, duration_s, 200.0, 4000.0, 30.0, 1e6, 2**32)
    board["values"] = np.column_stack(
        [700 - 100 * np.sin(board["t_s"]), 0.1 * np.cos(board["t_s"]), np.sin(board["t_s"])]
    )
    motors = device_stream(rng, duration_s, 50.0, 30.0, 20.0, 1e3, 32768)
    motors["values"] = np.column_stack([200 * np.sin(motors["t_s"]), 180 * np.sin(motors["t_s"])])
    camera = device_stream(rng, duration_s, 30.0, 15.0, 0.02, 1e6, None, extra_ns=35e6)
    return {"board": board, "motors": motors, "camera": camera}


UNITS = {"board": (1e6, 2**32), "motors": (1e3, 32768), "camera": (1e6, None)}


def fibercal(s: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    fits = {
        k: fit_clock(s[k]["device"], s[k]["host"], units_per_s=u, wrap=w)
        for k, (u, w) in UNITS.items()
    }
    exposure = fits["camera"].host_time_ns - 35e6
    out = {"exposure": exposure, "board_t": fits["board"].host_time_ns}
    for k, gap_s in (("board", 0.05), ("motors", 0.1)):
        out[k], _ = sample_linear(fits[k].host_time_ns, s[k]["values"], exposure, gap_s * 1e9)
    return out


def _mean_fit(device: np.ndarray, host: np.ndarray, units_per_s: float, wrap: int | None):
    d = device.astype(np.float64)
    if wrap:
        d = np.unwrap(d, period=wrap)
    x = (d - d[0]) / units_per_s
    b, a = np.polyfit(x, (host - host[0]) * 1e-9, 1)
    return host[0] + (a + b * x) * 1e9


def _asof_interp(t: np.ndarray, values: np.ndarray, query: np.ndarray) -> np.ndarray:
    cols = [f"v{j}" for j in range(values.shape[1])]
    stream = pd.DataFrame(values, columns=cols).assign(t=t, t_s=t)
    q = pd.DataFrame({"t": query})
    back = pd.merge_asof(q, stream, on="t", direction="backward")
    fwd = pd.merge_asof(q, stream, on="t", direction="forward")
    span = (fwd["t_s"] - back["t_s"]).to_numpy()
    w = np.where(span > 0, (query - back["t_s"].to_numpy()) / np.where(span > 0, span, 1), 0.0)
    return back[cols].to_numpy() + w[:, None] * (fwd[cols].to_numpy() - back[cols].to_numpy())


def baseline(s: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    t = {k: _mean_fit(s[k]["device"], s[k]["host"], u, w) for k, (u, w) in UNITS.items()}
    exposure = t["camera"] - 35e6
    out = {"exposure": exposure, "board_t": t["board"]}
    for k in ("board", "motors"):
        out[k] = _asof_interp(t[k], s[k]["values"], exposure)
    return out


def loop(s: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Mean fit and linear interpolation, one row at a time."""
    t = {}
    for k, (units, wrap) in UNITS.items():
        dev, host = s[k]["device"].tolist(), s[k]["host"].tolist()
        x, turns, prev = [], 0, dev[0]
        for d in dev:  # unwrap
            if wrap and d < prev - wrap // 2:
                turns += 1
            prev = d
            x.append((d + turns * (wrap or 0) - dev[0]) / units)
        n = len(x)
        sx = sy = sxx = sxy = 0.0
        for xi, hi in zip(x, host, strict=True):
            yi = (hi - host[0]) * 1e-9
            sx, sy, sxx, sxy = sx + xi, sy + yi, sxx + xi * xi, sxy + xi * yi
        b = (n * sxy - sx * sy) / (n * sxx - sx * sx)
        a = (sy - b * sx) / n
        t[k] = [host[0] + (a + b * xi) * 1e9 for xi in x]
    exposure = [te - 35e6 for te in t["camera"]]
    out = {"exposure": np.array(exposure), "board_t": np.array(t["board"])}
    for k in ("board", "motors"):
        ts, vals, j, rows = t[k], s[k]["values"].tolist(), 0, []
        for q in exposure:
            while j + 2 < len(ts) and ts[j + 1] <= q:
                j += 1
            w = (q - ts[j]) / (ts[j + 1] - ts[j])
            rows.append([v0 + w * (v1 - v0) for v0, v1 in zip(vals[j], vals[j + 1], strict=True)])
        out[k] = np.array(rows)
    return out


def timed(
    fns: dict[str, Callable], s: dict, repeats: int
) -> tuple[dict[str, float], dict[str, dict[str, np.ndarray]]]:
    """Best wall time of each method over ``repeats`` rounds in which they take turns."""
    best = dict.fromkeys(fns, np.inf)
    outs: dict[str, dict[str, np.ndarray]] = {}
    for _ in range(repeats):
        for key, fn in fns.items():
            t0 = time.perf_counter()
            outs[key] = fn(s)
            best[key] = min(best[key], time.perf_counter() - t0)
    return best, outs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=600.0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    s = make_session(args.duration_s)
    n_board = s["board"]["device"].size
    print(
        f"synthetic session of {args.duration_s:.0f} s: {n_board} board rows, "
        f"{s['motors']['device'].size} motor states, {s['camera']['device'].size} frames; "
        f"best of {args.repeats}"
    )
    methods = {
        "loop": ("baseline loop: mean fit + per-row Python", loop),
        "asof": ("baseline asof: mean fit + pandas merge_asof", baseline),
        "fibercal": ("fibercal: lower envelope + searchsorted", fibercal),
    }
    walls, outs = timed({k: fn for k, (_, fn) in methods.items()}, s, args.repeats)
    rate = {}
    for key, (label, _) in methods.items():
        wall, out = walls[key], outs[key]
        rate[key] = n_board / wall
        exp_err = np.abs(out["exposure"] - s["camera"]["true"]) * 1e-6
        board_err = np.abs(out["board_t"] - s["board"]["true"]) * 1e-6
        print(
            f"  {label:44s} {rate[key]:12,.0f} board rows/s ({wall * 1e3:6.1f} ms)  "
            f"exposure error max {exp_err.max():.3f} ms, board max {board_err.max():.3f} ms"
        )
    print(
        f"fibercal / baseline asof: {rate['fibercal'] / rate['asof']:.2f}x; "
        f"fibercal / baseline loop: {rate['fibercal'] / rate['loop']:.1f}x"
    )


if __name__ == "__main__":
    main()
