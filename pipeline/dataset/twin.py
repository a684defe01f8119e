"""Twin data for tests, benchmarks and studies: fast processed sessions and rendered frames.

:func:`twin_session` / :func:`write_twin_sessions` build processed-schema sessions straight from
the twin's devices (capture's protocol loop, no rendering, a camera-label error model);
:func:`render_frame` / :func:`random_postures` render Kinect frames of the marked finger at known
joint angles. See docs/pipeline.md (twin data).

>>> df = twin_session(seed=1, protocol="sweep")          # doctest: +SKIP
>>> write_twin_sessions(tmp_path, seeds=[1, 2, 3, 4])    # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from pipeline.capture import run_protocol
from pipeline.capture.protocols import build_timeline
from pipeline.config import compose, validate_config
from pipeline.dataset import processed_path, write_processed
from rig.config import JOINTS, MARKERS, RigConfig, default_rig
from rig.features import (
    LOAD_TAU_S,
    direction_from_flexor_mm,
    i0_from_rest_counts,
    rest_loads_from_samples,
    smooth_loads,
    tendon_mm_from_ticks,
    tendon_stretch_mm_from_loads,
)
from rig.kinematics import forward_kinematics
from rig.twin import make_twin_rig

#: Camera-label error of the marker pipeline per joint angle (1 sigma, deg): median |error|
#: about 0.67 sigma = 0.2 deg, the order bench_markers measures on rendered 720p frames.
LABEL_SIGMA_DEG = 0.3
#: Share of frames whose label the marker pipeline would reject (occlusion, blur, exit).
LABEL_MISSING_FRACTION = 0.03


class _Unread:
    """The twin's camera with its frames left unread: exposures and their truth still happen,
    but nothing is rendered or encoded."""

    def __init__(self, camera: Any) -> None:
        self._camera = camera

    def start(self) -> None:
        self._camera.start()

    def stop(self) -> None:
        self._camera.stop()

    def read(self, timeout_s: float = 1.0) -> None:
        return None


@dataclass
class _Streams:
    """An in-memory stand-in for the recording writer: keeps what the dataset rows need."""

    motor_t: list[int] = field(default_factory=list)
    motor_f: list[int] = field(default_factory=list)
    motor_e: list[int] = field(default_factory=list)
    load_f: list[float] = field(default_factory=list)
    load_e: list[float] = field(default_factory=list)
    board_t: list[int] = field(default_factory=list)
    board_c: list[int] = field(default_factory=list)
    board_fx: list[float] = field(default_factory=list)
    board_fz: list[float] = field(default_factory=list)
    truth: list[dict[str, Any]] = field(default_factory=list)
    stage_t: list[int] = field(default_factory=list)
    board_tendon: list[float] = field(default_factory=list)
    stage_mm: list[float] = field(default_factory=list)

    def write_motor_state(self, st: Any) -> None:
        self.motor_t.append(st.host_time_ns)
        self.motor_f.append(st.flexor_ticks)
        self.motor_e.append(st.extensor_ticks)
        self.load_f.append(st.flexor_load)
        self.load_e.append(st.extensor_load)

    def write_board(self, samples: list[Any]) -> None:
        for s in samples:
            self.board_t.append(s.host_time_ns)
            self.board_c.append(s.photodiode_counts)
            self.board_fx.append(s.force_x_n)
            self.board_fz.append(s.force_z_n)
            self.board_tendon.append(np.nan if s.tendon_force_n is None else s.tendon_force_n)

    def write_truth(self, records: list[dict[str, Any]]) -> None:
        self.truth.extend(records)

    def _ignore(self, *args: Any, **kwargs: Any) -> None:
        return None

    write_phase = write_motor_command = write_frame = write_event = _ignore
    maybe_flush = _ignore

    def write_stage(self, st: Any) -> None:
        self.stage_t.append(st.host_time_ns)
        self.stage_mm.append(st.position_mm)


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
        Extra Hydra overrides (e.g. ``["rig.twin.friction.enabled=false"]``).
    label_sigma_deg
        Camera-label error per joint (1 sigma, deg).
    """
    cfg = compose([f"protocol={protocol}", f"rig.seed={seed}", *(overrides or [])])
    typed = validate_config(cfg)
    rig_cfg = typed.rig
    timeline = build_timeline(typed.protocol, rig_cfg.finger, rig_cfg.seed, rig_cfg.stage)
    twin = make_twin_rig(rig_cfg)
    rig = dataclasses.replace(twin, camera=_Unread(twin.camera))
    streams = _Streams()
    rig.start()
    t0 = rig.clock.now_ns()
    try:
        # The sink takes the place of the recording writer (same write_* calls).
        stop_n = rig_cfg.stage.touch.stop_force_n if rig_cfg.stage.touch else None
        stats = run_protocol(
            rig, timeline, streams, rig_cfg.motor.rate_hz, progress=False,  # type: ignore[arg-type]
            touch_stop_n=stop_n,
        )  # fmt: skip
    finally:
        rig.stop()
    if stats.stopped_by != "completed":
        raise RuntimeError(f"twin session {seed}: {stats.stopped_by}")
    # The protocol loop hands the truth over once per tick; the last tick's is still pending.
    streams.truth.extend(rig.truth() if rig.truth is not None else [])
    return _rows(streams, timeline, rig_cfg, t0, seed, session, label_sigma_deg)


def _rows(
    s: _Streams,
    timeline: Any,
    rig_cfg: Any,
    t0: int,
    seed: int,
    session: str | None,
    label_sigma_deg: float,
) -> pd.DataFrame:
    """The processed-schema rows of one session's streams, one per camera exposure."""
    seg_starts = np.array([seg.start_s for seg in timeline.segments])
    rest_end_s = timeline.segments[0].end_s
    frames = [r for r in s.truth if r["source"] == "frame"]
    steps = [r for r in s.truth if r["source"] == "step"]
    t_step = np.array([r["t_ns"] for r in steps], dtype=np.float64)
    t_frame = np.array([r["t_ns"] for r in frames], dtype=np.float64)
    # Host-clock quantities at the exposure: the latest device report received by then.
    motor_t = np.asarray(s.motor_t, dtype=np.float64)
    board_t = np.asarray(s.board_t, dtype=np.float64)
    im = np.clip(np.searchsorted(motor_t, t_frame, side="right") - 1, 0, None)
    ib = np.clip(np.searchsorted(board_t, t_frame, side="right") - 1, 0, None)
    it = np.clip(np.searchsorted(t_step, t_frame, side="right") - 1, 0, None)
    counts = np.asarray(s.board_c, dtype=np.float64)
    t_rel_s = (board_t - t0) * 1e-9
    rest = (t_rel_s >= rest_end_s / 2) & (t_rel_s < rest_end_s)
    i0 = i0_from_rest_counts(counts[rest])
    flexor_mm = tendon_mm_from_ticks(np.asarray(s.motor_f)[im], 0, rig_cfg.motor)
    extensor_mm = tendon_mm_from_ticks(np.asarray(s.motor_e)[im], 0, rig_cfg.motor)
    m_rel_s = (motor_t - t0) * 1e-9
    m_rest = (m_rel_s >= rest_end_s / 2) & (m_rel_s < rest_end_s)
    load_f = np.asarray(s.load_f, dtype=np.float64)
    load_e = np.asarray(s.load_e, dtype=np.float64)
    # The loads smoothed as align and the front end smooth them, at the motors' own rate.
    lp_f, lp_e = (smooth_loads(m_rel_s, v, LOAD_TAU_S) for v in (load_f, load_e))
    stretch_f, stretch_e = tendon_stretch_mm_from_loads(
        lp_f[im], lp_e[im], rest_loads_from_samples(load_f[m_rest], load_e[m_rest]),
        rig_cfg.finger.tendon_compliance_mm_per_n, rig_cfg.motor,
    )  # fmt: skip
    stage_t = np.asarray(s.stage_t, dtype=np.float64)
    i_stage = np.clip(np.searchsorted(stage_t, t_frame, side="right") - 1, 0, None)
    fx = np.asarray(s.board_fx)[ib]
    fz = np.asarray(s.board_fz)[ib]
    rng = np.random.default_rng([int(seed), 7])
    true = {j: np.array([r[f"theta_{j}_deg"] for r in frames]) for j in JOINTS}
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
            "direction": direction_from_flexor_mm(flexor_mm),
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
            # The tendon's in-line cell (align's tendon_force_n) and, as the stage's encoder
            # last reported it, the stage (align's stage_mm).
            "tendon_force_n": np.asarray(s.board_tendon, dtype=np.float64)[ib],
            "stage_mm": np.asarray(s.stage_mm, dtype=np.float64)[i_stage],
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


# --------------------------------------------------------------------------------------------
# Rendered frames

#: Sub-pixel bits for cv2 drawing (1/16 px).
SHIFT_BITS = 4


@dataclass
class SyntheticFrame:
    """One rendered frame and its truth."""

    image_bgr: NDArray[np.uint8]  # (H, W, 3)
    centres_px: NDArray[np.float64]  # (5, 2) true marker centres, x right, y down
    angles_deg: tuple[float, float, float]  # dip, pip, mcp
    jpeg: bytes = field(default=b"", repr=False)


def project_markers(
    dip_deg: float,
    pip_deg: float,
    mcp_deg: float,
    rig: RigConfig | None = None,
    base_px: tuple[float, float] = (470.0, 230.0),
) -> NDArray[np.float64]:
    """Image positions of the five markers, shape ``(5, 2)``, base placed at ``base_px``."""
    rig = rig or default_rig()
    cam = rig.camera
    pts = forward_kinematics(dip_deg, pip_deg, mcp_deg, rig.finger).stacked()  # (5, 3) mm
    # Pinhole on the finger plane at distance_mm: u = cx + fx X / Z; the base sits at base_px.
    u = base_px[0] + cam.fx * pts[:, 0] / cam.distance_mm
    v = base_px[1] - cam.fy * pts[:, 2] / cam.distance_mm
    return np.stack([u, v], axis=1)


def render_frame(
    dip_deg: float,
    pip_deg: float,
    mcp_deg: float,
    *,
    rng: np.random.Generator | None = None,
    rig: RigConfig | None = None,
    base_px: tuple[float, float] = (470.0, 230.0),
    noise_sigma: float = 3.0,
    omit: tuple[str, ...] = (),
    colours: dict[str, tuple[int, int, int]] | None = None,
    extra: list[tuple[str, tuple[float, float], float]] | None = None,
    encode: bool = True,
) -> SyntheticFrame:
    """Render one 1280x720 frame of the finger at the given joint angles.

    Parameters
    ----------
    omit
        Markers not drawn (occluded).
    colours
        Override of marker BGR colours.
    extra
        Distractor discs ``(marker_colour_name | "bgr:B,G,R", (x, y), radius_px)``.
    """
    rig = rig or default_rig()
    rng = rng if rng is not None else np.random.default_rng(0)
    cam = rig.camera
    h, w = cam.height, cam.width
    centres = project_markers(dip_deg, pip_deg, mcp_deg, rig, base_px)
    # Grey background with a diagonal lighting gradient (multiplies everything drawn).
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    light = 0.75 + 0.35 * (xx / w) + 0.1 * (yy / h)  # (H, W)
    canvas = np.full((h, w, 3), 120, np.uint8)
    scale = 1 << SHIFT_BITS
    px_per_mm = cam.fx / cam.distance_mm
    # A light-grey printed finger body under the markers (low saturation, unlike the stickers).
    body = np.round(centres * scale).astype(np.int32)
    cv2.polylines(
        canvas, [body], False, (190, 190, 195), int(12 * px_per_mm), cv2.LINE_AA, SHIFT_BITS
    )
    spec = rig.markers
    for i, name in enumerate(MARKERS):
        if name in omit:
            continue
        bgr = (colours or {}).get(name, tuple(int(c) for c in getattr(spec, name).bgr))
        radius = getattr(spec, name).radius_mm * px_per_mm
        _disc(canvas, centres[i], radius, bgr)
    for colour, xy, radius in extra or []:
        if colour.startswith("bgr:"):
            bgr = tuple(int(c) for c in colour[4:].split(","))
        else:
            bgr = tuple(int(c) for c in getattr(spec, colour).bgr)
        _disc(canvas, np.asarray(xy, float), radius, bgr)
    img = canvas.astype(np.float32) * light[..., None]
    img += rng.normal(0.0, noise_sigma, img.shape).astype(np.float32)
    image = np.clip(img, 0, 255).astype(np.uint8)
    jpeg = b""
    if encode:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, cam.jpeg_quality])
        assert ok
        jpeg = buf.tobytes()
    return SyntheticFrame(image, centres, (dip_deg, pip_deg, mcp_deg), jpeg)


def _disc(canvas: NDArray[np.uint8], xy: NDArray[np.float64], radius_px: float, bgr) -> None:
    scale = 1 << SHIFT_BITS
    centre = (round(float(xy[0]) * scale), round(float(xy[1]) * scale))
    cv2.circle(canvas, centre, round(radius_px * scale), bgr, -1, cv2.LINE_AA, SHIFT_BITS)


def random_postures(n: int, seed: int = 0, rig: RigConfig | None = None) -> NDArray[np.float64]:
    """``(n, 3)`` dip, pip, mcp angles drawn uniformly in the operating ranges."""
    rig = rig or default_rig()
    ops = rig.finger.operating_deg
    lo = np.array([ops.dip[0], ops.pip[0], ops.mcp[0]])
    hi = np.array([ops.dip[1], ops.pip[1], ops.mcp[1]])
    return np.random.default_rng(seed).uniform(lo, hi, (n, 3))
