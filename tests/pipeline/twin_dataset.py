"""Processed-schema sessions straight from the twin, without rendering or detecting markers.

A test helper (and a fast proxy for calibration searches): it drives the twin through a
protocol exactly as ``pipeline.capture.run_protocol`` does, but instead of recording JPEG frames
and running extract + align, it builds one row per camera exposure from what the devices
reported (motor ticks with their read noise, board photodiode counts after the moving average,
the load cells) and labels the row with the twin's true joint angles plus a camera-label error
model (~0.2 deg median per joint, a few frames without a label). The columns follow
:mod:`pipeline.dataset` (``COLUMNS`` + ``TRUTH_COLUMNS``), plus ``flexor_load`` and
``extensor_load`` (motor present load, 0.1 % of stall torque) and the tendon stretch from them
(``flexor_stretch_mm``, ``extensor_stretch_mm``, zero at the rest phase's loads, as align).

Examples
--------
>>> df = twin_session(seed=1, protocol="sweep")          # doctest: +SKIP
>>> write_twin_sessions(tmp_path, seeds=[1, 2, 3, 4])    # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.capture.protocols import build_timeline
from pipeline.config import compose, validate_config
from pipeline.dataset import processed_path, write_processed
from rig.features import (
    direction_from_flexor_mm,
    i0_from_rest_counts,
    rest_loads_from_samples,
    tendon_mm_from_ticks,
    tendon_stretch_mm_from_loads,
)
from rig.sim import make_sim_rig

#: Camera-label error of the marker pipeline per joint angle (1 sigma, deg): median |error|
#: about 0.67 sigma = 0.2 deg, the order bench_markers measures on rendered 720p frames.
LABEL_SIGMA_DEG = 0.3
#: Share of frames whose label the marker pipeline would reject (occlusion, blur, exit).
LABEL_MISSING_FRACTION = 0.03


def twin_session(
    seed: int,
    protocol: str = "mixed",
    session: str | None = None,
    overrides: list[str] | None = None,
    label_sigma_deg: float = LABEL_SIGMA_DEG,
) -> pd.DataFrame:
    """One twin session as a processed-schema frame (one row per camera exposure).

    Parameters
    ----------
    seed
        ``rig.seed`` of the session (pre-tension, geometry, friction, noise draws).
    protocol
        Name of a ``configs/protocol`` file.
    session
        Session name (default ``twin-s<seed>``).
    overrides
        Extra Hydra overrides (e.g. ``["rig.sim.friction.enabled=false"]``).
    label_sigma_deg
        Camera-label error per joint (1 sigma, deg).
    """
    cfg = compose([f"protocol={protocol}", f"rig.seed={seed}", *(overrides or [])])
    typed = validate_config(cfg)
    rig_cfg = typed.rig
    timeline = build_timeline(typed.protocol, rig_cfg.finger, rig_cfg.seed)
    rig = make_sim_rig(rig_cfg)
    rate_hz = rig_cfg.motor.rate_hz
    # The camera is started for its exposure instants and its truth records; frames are never
    # read, so nothing is rendered or encoded.
    rig.start()
    t0 = rig.clock.now_ns()
    dt_ns = round(1e9 / rate_hz)
    from pipeline.capture import _tendon_goal_ticks

    motor_t, motor_f, motor_e, load_f, load_e = [], [], [], [], []
    board_t, board_c, board_fx, board_fz = [], [], [], []
    truth: list[dict] = []
    seg_starts = np.array([s.start_s for s in timeline.segments])
    rest_end_s = timeline.segments[0].end_s
    n_ticks = int(np.ceil(timeline.duration_s * rate_hz)) + 1
    for k in range(n_ticks):
        rig.clock.sleep_until_ns(t0 + k * dt_ns)
        sp = timeline.setpoint_at(k / rate_hz)
        rig.stage.set_surface(sp.segment.surface)
        rig.motors.write_goal(*_tendon_goal_ticks(sp.total_deg))
        rig.stage.move_to(sp.depth_mm)
        st = rig.motors.read_state()
        motor_t.append(st.host_time_ns)
        motor_f.append(st.flexor_ticks)
        motor_e.append(st.extensor_ticks)
        load_f.append(st.flexor_load)
        load_e.append(st.extensor_load)
        for s in rig.board.read():
            board_t.append(s.host_time_ns)
            board_c.append(s.photodiode_counts)
            board_fx.append(s.force_x_n)
            board_fz.append(s.force_z_n)
        truth.extend(rig.truth())
    rig.stop()

    frames = [r for r in truth if r["source"] == "frame"]
    steps = [r for r in truth if r["source"] == "step"]
    t_step = np.array([r["t_ns"] for r in steps], dtype=np.float64)
    t_frame = np.array([r["t_ns"] for r in frames], dtype=np.float64)
    # Host-clock quantities at the exposure: the latest device report received by then.
    motor_t = np.asarray(motor_t, dtype=np.float64)
    board_t = np.asarray(board_t, dtype=np.float64)
    im = np.clip(np.searchsorted(motor_t, t_frame, side="right") - 1, 0, None)
    ib = np.clip(np.searchsorted(board_t, t_frame, side="right") - 1, 0, None)
    it = np.clip(np.searchsorted(t_step, t_frame, side="right") - 1, 0, None)
    counts = np.asarray(board_c, dtype=np.float64)
    t_rel_s = (board_t - t0) * 1e-9
    rest = (t_rel_s >= rest_end_s / 2) & (t_rel_s < rest_end_s)
    i0 = i0_from_rest_counts(counts[rest])
    flexor_mm = tendon_mm_from_ticks(np.asarray(motor_f)[im], 0, rig_cfg.motor)
    extensor_mm = tendon_mm_from_ticks(np.asarray(motor_e)[im], 0, rig_cfg.motor)
    m_rel_s = (motor_t - t0) * 1e-9
    m_rest = (m_rel_s >= rest_end_s / 2) & (m_rel_s < rest_end_s)
    load_f = np.asarray(load_f, dtype=np.float64)
    load_e = np.asarray(load_e, dtype=np.float64)
    stretch_f, stretch_e = tendon_stretch_mm_from_loads(
        load_f[im], load_e[im], rest_loads_from_samples(load_f[m_rest], load_e[m_rest]),
        rig_cfg.finger.tendon_compliance_mm_per_n, rig_cfg.motor,
    )  # fmt: skip
    fx = np.asarray(board_fx)[ib]
    fz = np.asarray(board_fz)[ib]

    rng = np.random.default_rng([int(seed), 7])
    true = {j: np.array([r[f"theta_{j}_deg"] for r in frames]) for j in ("dip", "pip", "mcp")}
    noisy = {j: v + label_sigma_deg * rng.standard_normal(v.size) for j, v in true.items()}
    label_ok = rng.random(t_frame.size) >= LABEL_MISSING_FRACTION
    t_rel_frame = (t_frame - t0) * 1e-9
    phase_idx = np.clip(np.searchsorted(seg_starts, t_rel_frame, side="right") - 1, 0, None)
    name = session or f"twin-s{seed}"
    df = pd.DataFrame(
        {
            "t_s": t_rel_frame - t_rel_frame[0],
            "session": name,
            "frame": np.array([r["frame_index"] for r in frames], dtype=np.int64),
            "flexor_mm": flexor_mm,
            "extensor_mm": extensor_mm,
            "intensity_ratio": counts[ib] / i0,
            "photodiode_v": counts[ib] * rig_cfg.board.vref_v / (1 << rig_cfg.board.adc_bits),
            "force_n": np.hypot(fx, fz),
            "theta_dip_deg": np.where(label_ok, noisy["dip"], np.nan),
            "theta_pip_deg": np.where(label_ok, noisy["pip"], np.nan),
            "theta_mcp_deg": np.where(label_ok, noisy["mcp"], np.nan),
            "theta_total_deg": np.where(
                label_ok, noisy["dip"] + noisy["pip"] + noisy["mcp"], np.nan
            ),
            "label_ok": label_ok,
            "direction": direction_from_flexor_mm(flexor_mm).astype(np.int64),
            # As align names them: "<kind>[<segment index>]".
            "phase": [f"{timeline.segments[i].kind}[{i}]" for i in phase_idx],
            "true_theta_dip_deg": true["dip"],
            "true_theta_pip_deg": true["pip"],
            "true_theta_mcp_deg": true["mcp"],
            "true_theta_total_deg": true["dip"] + true["pip"] + true["mcp"],
            "true_force_n": np.array([steps[i]["force_n"] for i in it]),
            "flexor_load": load_f[im],
            "extensor_load": load_e[im],
            "flexor_stretch_mm": stretch_f,
            "extensor_stretch_mm": stretch_e,
        }
    )
    return df


def write_twin_sessions(
    processed_dir: str | Path,
    seeds: list[int] | tuple[int, ...] = (1, 2, 3, 4),
    protocol: str = "mixed",
    overrides: list[str] | None = None,
) -> list[Path]:
    """Write ``twin-s<seed>.parquet`` for each seed into ``processed_dir``; return the paths."""
    out = []
    for seed in seeds:
        df = twin_session(seed, protocol, overrides=overrides)
        out.append(write_processed(df, processed_path(processed_dir, f"twin-s{seed}")))
    return out
