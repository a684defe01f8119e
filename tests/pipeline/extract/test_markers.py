"""Marker detection and joint angles on synthetic 720p JPEG frames with known postures."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.config import ConfigError, MarkersConfig, compose, validate_config
from pipeline.dataset.twin import random_postures, render_frame
from pipeline.extract.detection import compile_config, hsv_mask
from pipeline.extract.markers import (
    FrameResult,
    MarkerTracker,
    angles_from_jpeg_frames,
    detect_in_frame,
    detect_in_jpeg,
    joint_angles_from_marker_array,
    joint_angles_from_markers,
    marker_centroids_from_frame,
)
from rig.config import MARKERS, default_rig
from rig.twin import make_twin_rig, run_sweep
from tests.helpers.twin_rig import twin_config

#: Twin camera events off: every frame shows all five markers, sharp.
NO_EVENTS = {
    "twin__camera__blur_probability": 0.0,
    "twin__camera__occlusion_probability": 0.0,
    "twin__camera__exit_probability": 0.0,
}


@pytest.fixture(scope="module")
def cfg():
    return compose().markers


@pytest.fixture(scope="module")
def frames():
    postures = random_postures(30, seed=7)
    return [render_frame(*p, rng=np.random.default_rng(i)) for i, p in enumerate(postures)]


def _errors(results: list[FrameResult], frames) -> np.ndarray:
    got = np.array([r.angles_deg[:3] for r in results])  # (N, 3) dip, pip, mcp
    true = np.array([f.angles_deg for f in frames])
    return np.abs(got - true)


# --------------------------------------------------------------------------------------------
# Angles


def test_angles_sign_and_total() -> None:
    # Finger pointing right, each joint bending further down the image (+y): all flexion.
    c = {"base": (0, 0), "mcp": (10, 0), "pip": (20, 10), "dip": (20, 20), "tip": (10, 30)}
    dip, pip, mcp, total = joint_angles_from_markers(c)
    assert (dip, pip, mcp) == pytest.approx((45.0, 45.0, 45.0))
    assert total == pytest.approx(135.0)
    mirrored = joint_angles_from_markers(c, flexion_sign=-1)
    assert mirrored == pytest.approx((-45.0, -45.0, -45.0, -135.0))


def test_angles_missing_marker_is_nan() -> None:
    c = {"base": (0, 0), "mcp": (10, 0), "pip": (20, 0), "dip": (30, 0), "tip": None}
    dip, pip, mcp, total = joint_angles_from_markers(c)
    assert math.isnan(dip) and math.isnan(total)
    assert pip == pytest.approx(0.0) and mcp == pytest.approx(0.0)


def test_vectorised_matches_scalar() -> None:
    rng = np.random.default_rng(1)
    arr = rng.uniform(0, 100, (8, 5, 2))
    vec = joint_angles_from_marker_array(arr)
    for row, c in zip(vec, arr, strict=True):
        scalar = joint_angles_from_markers(dict(zip(MARKERS, map(tuple, c), strict=True)))
        np.testing.assert_allclose(row, scalar)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-180, 180),
    st.floats(0.2, 5.0),
    st.tuples(st.floats(-500, 500), st.floats(-500, 500)),
    st.integers(0, 10_000),
)
def test_angles_invariant_to_rotation_scale_translation(rot_deg, zoom, shift, seed) -> None:
    rng = np.random.default_rng(seed)
    c = np.cumsum(rng.uniform(5, 50, (5, 2)), axis=0)  # (5, 2)
    r = np.radians(rot_deg)
    rot = np.array([[np.cos(r), -np.sin(r)], [np.sin(r), np.cos(r)]])
    moved = zoom * c @ rot.T + np.asarray(shift)
    np.testing.assert_allclose(
        joint_angles_from_marker_array(moved), joint_angles_from_marker_array(c), atol=1e-7
    )


# --------------------------------------------------------------------------------------------
# Accuracy on synthetic frames


def test_jpeg_accuracy_meets_extract_target(cfg, frames) -> None:
    tracker = MarkerTracker(cfg)
    results = [detect_in_jpeg(f.jpeg, cfg, tracker) for f in frames]
    assert all(r.label_ok for r in results), [r.flags for r in results if not r.label_ok]
    err = _errors(results, frames)
    assert np.median(err) <= 0.3, np.median(err, axis=0)
    assert np.percentile(err, 95) <= 1.0, np.percentile(err, 95, axis=0)


def test_full_resolution_centroids_are_subpixel(cfg, frames) -> None:
    err = []
    for f in frames[:10]:
        got = marker_centroids_from_frame(f.image_bgr, cfg)
        err.extend(np.hypot(*(np.array(got[m]) - f.centres_px[i])) for i, m in enumerate(MARKERS))
    assert np.median(err) < 0.1 and max(err) < 0.3


def test_flexion_sign_for_a_mirrored_view(frames) -> None:
    f = frames[0]
    mirrored = np.ascontiguousarray(f.image_bgr[:, ::-1])  # finger points left, still bends down
    plain = detect_in_frame(mirrored, compose().markers, hard_stops_deg=[[-90, 0]] * 3)
    assert np.allclose(plain.angles_deg[:3], -np.array(f.angles_deg), atol=1.0)
    flipped = detect_in_frame(mirrored, compose(["markers.flexion_sign=-1"]).markers)
    assert flipped.label_ok
    assert np.allclose(flipped.angles_deg[:3], f.angles_deg, atol=1.0)


def test_dataclass_config_is_accepted(cfg, frames) -> None:
    typed = validate_config(compose()).markers
    assert isinstance(typed, MarkersConfig)
    f = frames[0]
    assert marker_centroids_from_frame(f.image_bgr, typed) == marker_centroids_from_frame(
        f.image_bgr, cfg
    )


def test_deterministic(cfg, frames) -> None:
    a = [detect_in_jpeg(f.jpeg, cfg) for f in frames[:3]]
    b = [detect_in_jpeg(f.jpeg, cfg) for f in frames[:3]]
    assert a == b


# --------------------------------------------------------------------------------------------
# Flags


def test_occluded_marker_is_missing(cfg) -> None:
    f = render_frame(20, 30, 40, omit=("pip",))
    r = detect_in_jpeg(f.jpeg, cfg)
    assert r.centroids_px["pip"] is None and "missing:pip" in r.flags and not r.label_ok
    assert all(math.isnan(a) for a in r.angles_deg[1:])  # pip and mcp need pip; so does total
    assert math.isnan(r.angles_deg[0])  # dip needs pip too (link pip->dip)
    assert marker_centroids_from_frame(f.image_bgr, cfg)["pip"] is None


def test_similar_distractor_is_ambiguous(cfg) -> None:
    radius = 3.0 * 605.0 / 400.0
    f = render_frame(20, 30, 40, extra=[("tip", (1000.0, 600.0), radius)])
    r = detect_in_jpeg(f.jpeg, cfg)
    assert "ambiguous:tip" in r.flags and not r.label_ok
    assert marker_centroids_from_frame(f.image_bgr, cfg)["tip"] is None


def test_distractors_rejected_by_circularity_and_area(cfg) -> None:
    f = render_frame(20, 30, 40, extra=[("tip", (1000.0, 600.0), 60.0)])  # too big
    img = f.image_bgr.copy()
    tip = tuple(int(c) for c in default_rig().markers.tip.bgr)
    cv2.line(img, (900, 100), (1100, 140), tip, 5)  # right size, not round
    r = detect_in_frame(img, cfg)
    assert r.label_ok, r.flags
    truth = f.centres_px[MARKERS.index("tip")]
    assert np.hypot(*(np.array(r.centroids_px["tip"]) - truth)) < 0.3


def test_implausible_angle_is_flagged(cfg) -> None:
    f = render_frame(20, 30, 40)
    stops = {"dip": [0.0, 10.0], "pip": [0.0, 65.0], "mcp": [0.0, 90.0]}
    r = detect_in_jpeg(f.jpeg, cfg, hard_stops_deg=stops)
    assert r.flags == ("implausible:dip",) and not r.label_ok
    assert detect_in_jpeg(f.jpeg, cfg).label_ok  # inside the rig's own stops


def test_red_hue_wraps(cfg) -> None:
    # Two reds either side of hue 0: hue 176 (B > G) and hue 3 (G > B).
    hsv = cv2.cvtColor(np.uint8([[[60, 30, 200], [30, 45, 200]]]), cv2.COLOR_BGR2HSV)
    assert hsv[0, 0, 0] > 170 and hsv[0, 1, 0] < 5
    mask = hsv_mask(hsv, compile_config(cfg).markers[0])
    assert mask.tolist() == [[255, 255]]
    for bgr in ([60, 30, 200], [30, 45, 200]):
        f = render_frame(10, 10, 10, colours={"base": tuple(bgr)})
        assert detect_in_jpeg(f.jpeg, cfg).label_ok


# --------------------------------------------------------------------------------------------
# Tracking


def test_tracker_follows_and_recovers(cfg) -> None:
    tracker = MarkerTracker(cfg)
    scale = compile_config(cfg).decode_scale
    for k, dx in enumerate(np.linspace(0.0, 60.0, 7)):  # 10 px a frame, inside the ROI margin
        f = render_frame(20, 30, 40, base_px=(470.0 + dx, 230.0))
        r = detect_in_jpeg(f.jpeg, cfg, tracker)
        assert r.label_ok, (k, r.flags)
        assert set(tracker.last_px) == set(MARKERS)
        assert np.allclose([r.centroids_px[m] for m in MARKERS], f.centres_px, atol=0.5)
    lost = render_frame(20, 30, 40, base_px=(470.0, 230.0), omit=("tip",))
    r = detect_in_jpeg(lost.jpeg, cfg, tracker, scale=scale)
    assert "missing:tip" in r.flags and "tip" not in tracker.last_px
    # Jump far beyond the ROI: every marker is re-found by the full-frame fallback.
    far = render_frame(20, 30, 40, base_px=(200.0, 300.0))
    r = detect_in_jpeg(far.jpeg, cfg, tracker)
    assert r.label_ok
    assert np.allclose([r.centroids_px[m] for m in MARKERS], far.centres_px, atol=0.5)


@pytest.mark.parametrize("jump_px", [60.0, 72.0, 76.0, 90.0])
def test_tracker_jump_to_roi_edge_falls_back_accurately(cfg, jump_px: float) -> None:
    tracker = MarkerTracker(cfg)
    assert detect_in_jpeg(render_frame(20, 30, 40).jpeg, cfg, tracker).label_ok
    f = render_frame(20, 30, 40, base_px=(470.0 + jump_px, 230.0))
    r = detect_in_jpeg(f.jpeg, cfg, tracker)
    assert r.label_ok, r.flags
    assert np.allclose([r.centroids_px[m] for m in MARKERS], f.centres_px, atol=0.3)


def test_marker_cut_by_frame_edge_is_missing(cfg) -> None:
    # The base sits on the left edge of the frame: half a sticker gives no trustworthy centre.
    f = render_frame(0, 0, 0, base_px=(1.0, 300.0))
    r = detect_in_jpeg(f.jpeg, cfg)
    assert r.flags == ("missing:base",)


def test_results_table(cfg, frames) -> None:
    from pipeline.extract.markers import results_to_frame

    results = [detect_in_jpeg(f.jpeg, cfg) for f in frames[:3]]
    results.append(detect_in_jpeg(render_frame(10, 10, 10, omit=("tip",)).jpeg, cfg))
    table = results_to_frame(results)
    assert len(table) == 4 and table["label_ok"].tolist() == [True, True, True, False]
    assert np.isnan(table["tip_x_px"].iloc[3]) and table["flags"].iloc[3] == "missing:tip"
    np.testing.assert_allclose(table["theta_dip_deg"].iloc[0], results[0].angles_deg[0])


def test_tracker_ignores_distractor_outside_roi(cfg) -> None:
    tracker = MarkerTracker(cfg)
    assert detect_in_jpeg(render_frame(20, 30, 40).jpeg, cfg, tracker).label_ok
    radius = 3.0 * 605.0 / 400.0
    f = render_frame(20, 30, 40, extra=[("tip", (1000.0, 600.0), radius)])
    assert detect_in_jpeg(f.jpeg, cfg, tracker).label_ok


def test_parallel_matches_serial(cfg, frames) -> None:
    jpegs = [f.jpeg for f in frames[:12]]
    serial = angles_from_jpeg_frames(iter(jpegs), cfg, n_jobs=1, chunk_size=5, progress=False)
    parallel = angles_from_jpeg_frames(iter(jpegs), cfg, n_jobs=2, chunk_size=5, progress=False)
    assert serial == parallel and len(serial) == 12
    assert _errors(serial, frames[:12]).max() < 1.5


# --------------------------------------------------------------------------------------------
# Config


def test_thresholds_match_rig_colours(cfg) -> None:
    params = compile_config(cfg)
    spec = default_rig().markers
    for name in MARKERS:
        bgr = np.uint8([[getattr(spec, name).bgr]])
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        inside = {mp.name for mp in params.markers if hsv_mask(hsv, mp)[0, 0]}
        assert inside == {name}, (name, hsv.tolist(), inside)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("markers.tip.hue=[140,190]", r"markers\.tip\.hue: must lie in 0-179"),
        ("markers.pip.sat=[200,100]", r"markers\.pip\.sat: range min 200"),
        ("markers.dip.val=[0,300]", r"markers\.dip\.val: must lie in 0-255"),
        ("markers.flexion_sign=2", r"markers\.flexion_sign: must be one of"),
        ("markers.decode_scale=3", r"markers\.decode_scale: must be one of"),
        # Written backwards: over most of the hue circle, every frame ambiguous.
        (
            "markers.mcp.hue=[70,50]",
            r"markers\.mcp\.hue: \[70, 50\] spans 160 of 180 hues .* of base, pip, dip, tip; "
            r"reversed\? \[50, 70\] \(`make markers-tune`",
        ),
        ("markers.base.hue=[10,170]", r"markers\.base\.hue: .*reversed\? \[170, 10\]"),
    ],
)
def test_bad_config_names_the_key(override: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        validate_config(compose([override]))
    with pytest.raises(ConfigError, match=message):
        compile_config(compose([override]).markers)


def test_wrapped_hue_is_valid() -> None:
    cfg = validate_config(compose(["markers.tip.hue=[170,10]"]))
    assert compile_config(cfg.markers).markers[MARKERS.index("tip")].wrap


# --------------------------------------------------------------------------------------------
# markers-tune


def test_markers_tune_writes_sheet(tmp_path, capsys) -> None:
    from pipeline.extract import tune
    from tests.helpers.cli import run_command

    def command(*args: str) -> int:
        return run_command(tune, list(args))

    image = tmp_path / "frame.jpg"
    image.write_bytes(render_frame(20, 30, 40).jpeg)
    out = tmp_path / "sheet.png"
    mine = [f"markers_tune.image={image}", f"markers_tune.out_path={out}"]
    assert command(*mine, "markers.tip.hue=[138,162]") == 0
    sheet = cv2.imread(str(out))
    assert sheet.shape[1] == 1280 and sheet.shape[0] > 720
    assert f"wrote {out}\n" in capsys.readouterr().out
    assert command(*mine, "markers.tip.hue=[140,190]") == 1
    assert "markers.tip.hue" in capsys.readouterr().err
    assert command() == 1
    assert capsys.readouterr().err.startswith("error: markers_tune.image: missing")


def test_windowed_whole_search_matches_plain_detection(cfg, frames) -> None:
    from pipeline.extract.detection import _merge_boxes, decode_jpeg, detect_marker, search_whole

    params = compile_config(cfg)
    img = decode_jpeg(frames[0].jpeg, 2)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    for mp in params.markers:
        fast, plain = search_whole(img, hsv, mp, params, 2), detect_marker(img, hsv, mp, params, 2)
        assert fast.status == plain.status == "ok"
        assert np.allclose(fast.xy_px, plain.xy_px, atol=1e-9)
    boxes = _merge_boxes([[0, 0, 10, 10], [30, 30, 40, 40], [5, 5, 20, 20], [19, 0, 31, 31]])
    assert boxes == [[0, 0, 40, 40]]
    assert _merge_boxes([[0, 0, 10, 10], [10, 0, 20, 10]]) == [[0, 0, 10, 10], [10, 0, 20, 10]]


# --------------------------------------------------------------------------------------------
# Labels on the twin's own frames (real rendering, the twin's MJPG encoder, real decoding)


@pytest.fixture(scope="module")
def twin_sweep():
    """The twin at rest and flexed, events off: frames, truth per frame and the camera."""
    cfg = twin_config(3, twin__camera__noise_bank_size=2, **NO_EVENTS)
    rig = make_twin_rig(cfg)
    res = run_sweep(rig, [0.0, 60.0, 120.0], dwell_s=0.3, control_hz=50, read_camera=True)
    truth = {r["frame_index"]: r for r in res.truth if r["source"] == "frame"}
    return rig.camera, res.frames[::2], truth


def _offsets_px(result: FrameResult, markers_px: dict) -> np.ndarray:
    """``(5, 2)`` detected minus true marker position, full-resolution pixels."""
    return np.array([np.subtract(result.centroids_px[m], markers_px[m]) for m in MARKERS])


def test_twin_labels_of_the_fixed_metacarpal_are_unbiased(cfg, twin_sweep) -> None:
    # The base joint never moves, so the base and MCP markers sit on the same pixels in every
    # frame and session: whatever error the camera's JPEG makes there is a constant label bias
    # (with 4:2:0 chroma it is a fraction of a pixel: a few tenths of a degree at MCP and PIP).
    _, frames, truth = twin_sweep
    offsets, bias = [], []
    for frame in frames:
        true = truth[frame.index]
        res = detect_in_jpeg(frame.data, cfg)
        assert res.label_ok, res.flags
        offsets.append(_offsets_px(res, true["markers_px"]))
        true_deg = [true[f"theta_{j}_deg"] for j in ("dip", "pip", "mcp", "total")]
        bias.append(np.subtract(res.angles_deg, true_deg))
    mean_px, mean_deg = np.mean(offsets, axis=0), np.mean(bias, axis=0)
    assert len(frames) >= 10
    assert np.all(np.abs(mean_px[:2, 1]) < 0.05), mean_px  # base, mcp: across the links
    assert abs(mean_deg[2]) < 0.06 and abs(mean_deg[1]) < 0.08, mean_deg  # mcp, pip


def test_twin_centroids_across_the_links_wherever_the_bench_puts_the_finger(
    cfg, twin_sweep
) -> None:
    # The same scene moved down the image in sub-pixel and block-sized steps: the vertical error of
    # the static markers (across the metacarpal, where it turns into angle error) stays small
    # wherever the bench puts them (4:2:0 chroma gave 0.04-0.06 px rms, up to 0.15 px).
    camera, _, _ = twin_sweep
    scene = camera.last_scene
    errors = []
    for dy_px in np.arange(-8.0, 8.0, 0.5):
        moved = dict(scene, px=scene["px"] + [0.0, dy_px])
        res = detect_in_jpeg(camera.renderer.encode(moved), cfg)
        errors.append(_offsets_px(res, dict(zip(MARKERS, moved["px"], strict=True)))[:, 1])
    rms_px = np.sqrt(np.mean(np.square(errors), axis=0))
    assert np.all(rms_px[:2] < 0.03), rms_px  # base, mcp
