"""The twin's devices: protocols, determinism, clamping, ADC, clocks, camera, config errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from rig.config import CONFIG_DIR, MARKERS, ConfigError, load_rig_config
from rig.interfaces import Camera, Clock, ContactStage, MotorBus, SensorBoard
from rig.kinematics import mm_from_ticks, ticks_from_mm
from rig.twin import make_twin_rig, run_sweep
from rig.twin.optics import photodiode_counts
from tests.helpers.twin_rig import QUIET, started_rig, twin_config

#: Camera tests: a small noise bank keeps start-up fast.
FAST_CAMERA = {"twin__camera__noise_bank_size": 2}
NO_EVENTS = {
    "twin__camera__blur_probability": 0.0,
    "twin__camera__occlusion_probability": 0.0,
    "twin__camera__exit_probability": 0.0,
}


def test_devices_satisfy_the_protocols() -> None:
    rig = make_twin_rig(twin_config(0))
    assert rig.kind == "twin" and callable(rig.truth)
    assert isinstance(rig.camera, Camera) and isinstance(rig.board, SensorBoard)
    assert isinstance(rig.motors, MotorBus) and isinstance(rig.stage, ContactStage)
    assert isinstance(rig.clock, Clock)
    rig.start()
    rig.stop()
    rig.stop()  # safe twice


def test_nothing_sleeps_and_reads_never_advance_time() -> None:
    rig = started_rig(twin_config(0, **FAST_CAMERA), camera=True)
    t0 = rig.clock.now_ns()
    assert rig.camera.read(timeout_s=1.0) is None  # no frame is due yet
    assert rig.board.read() == [] and rig.clock.now_ns() == t0
    rig.clock.sleep_until_ns(t0 + 500_000_000)
    samples = rig.board.read()
    assert 90 <= len(samples) <= 101  # ~200 Hz for 0.5 s, minus latency and drift
    assert all(s.host_time_ns <= rig.clock.now_ns() for s in samples)
    assert [s.seq for s in samples] == list(range(len(samples)))
    rig.stop()


def _session(seed: int) -> tuple[list, list[bytes], list]:
    cfg = twin_config(seed, **FAST_CAMERA)
    res = run_sweep(make_twin_rig(cfg), [0.0, 40.0], dwell_s=0.3, control_hz=50, read_camera=True)
    return res.board, [f.data for f in res.frames], res.truth


def test_same_seed_same_bytes_different_seed_different_session() -> None:
    a, b, c = _session(21), _session(21), _session(22)
    assert a[0] == b[0] and a[1] == b[1] and len(a[1]) >= 15
    assert [r for r in a[2]] == [r for r in b[2]]
    assert a[0] != c[0] and a[1] != c[1]
    assert a[2][0]["pretension_n"] != c[2][0]["pretension_n"]


def test_a_background_bank_is_reused_only_from_the_same_settings_and_noise_state() -> None:
    # Frames from a reused bank equal a built one's: the same-seed sessions above, byte for byte.
    def bank(seed: int, **overrides: object) -> list:
        rig = started_rig(twin_config(seed, **FAST_CAMERA, **overrides), camera=True)
        rig.stop()
        return rig.camera.renderer._bank

    first = bank(31)
    assert bank(31) is first
    assert bank(32) is not first and bank(31, twin__camera__noise_sigma=3.0) is not first
    assert all(not img.flags.writeable for img in first)  # shared, so never drawn into


def test_motor_commands_are_clamped_to_safe_travel() -> None:
    cfg = twin_config(0)
    rig = started_rig(cfg)
    # Goals and states are tendon ticks from the rest pose read at start.
    state = rig.motors.read_state()
    assert abs(state.flexor_ticks) <= 1 and abs(state.extensor_ticks) <= 1
    ok = rig.motors.write_goal(100, 200)
    assert not ok.clamped and (ok.flexor_ticks, ok.extensor_ticks) == (100, 200)
    far = rig.motors.write_goal(100_000, -100_000)
    assert far.clamped
    lo, hi = cfg.motor.safe_travel_mm
    assert float(mm_from_ticks(far.flexor_ticks)) == pytest.approx(hi, abs=0.02)
    assert float(mm_from_ticks(far.extensor_ticks)) == pytest.approx(lo, abs=0.02)
    # The motor moves at the profile velocity, not instantly.
    rig.clock.advance_s(0.1)
    moved = float(mm_from_ticks(rig.motors.read_state().flexor_ticks))
    assert 0.5 < moved < 1.5  # ~9.6 mm/s of tendon on the 8 mm pulley
    assert rig.motors.read_state().flexor_load > 0


def test_rest_ticks_and_read_noise_vary() -> None:
    rests = {make_twin_rig(twin_config(s)).motors.rest_ticks for s in range(5)}
    assert len(rests) > 1
    rig = started_rig(twin_config(0))
    reads = {rig.motors.read_state().flexor_ticks for _ in range(50)}
    assert reads == {-1, 0, 1}


def test_adc_clips_and_quantises() -> None:
    assert photodiode_counts(-1.0, 10, 5.0) == 0
    assert photodiode_counts(6.0, 10, 5.0) == 1023
    assert photodiode_counts(2.5, 10, 5.0) == 512
    counts = photodiode_counts(np.array([0.0, 4.999, 5.0]), 10, 5.0)
    assert list(counts) == [0, 1023, 1023]
    # A hot LED saturates the 0-5 V input at the top count.
    cfg = twin_config(0, **QUIET, twin__optics__led__full_scale_v=8.0)
    rig = started_rig(cfg)
    rig.clock.advance_s(0.2)
    assert {s.photodiode_counts for s in rig.board.read()} == {1023}


def test_board_moving_average_smooths_noise() -> None:
    stds = {}
    for n in (1, 8):
        cfg = twin_config(3, board__moving_average_n=n, twin__optics__led__amplifier_noise_v=0.02)
        rig = started_rig(cfg)
        rig.clock.advance_s(2.0)
        stds[n] = np.std([s.photodiode_counts for s in rig.board.read()[10:]])
    assert stds[8] < 0.6 * stds[1]


def test_clocks_drift_as_configured() -> None:
    cfg = twin_config(9)
    rig = started_rig(cfg)
    rig.clock.advance_s(10.0)
    truth = rig.truth()
    session = truth[0]
    drift = session["board_clock"]["drift_ppm"]
    lo, hi = cfg.twin.clocks.board_drift_ppm
    assert lo <= abs(drift) <= hi
    steps = [r for r in truth if r["source"] == "step"]
    t = np.array([r["t_ns"] for r in steps], dtype=float)
    dev = np.unwrap(np.array([r["board_device_time_us"] for r in steps], float), period=2**32)
    slope = np.polyfit((t - t[0]) * 1e-3, dev - dev[0], 1)[0]
    assert (slope - 1) * 1e6 == pytest.approx(drift, abs=2.0)
    # The board's samples are nominally 5000 us apart in its own time.
    assert np.median(np.diff(dev)) == pytest.approx(1e6 / cfg.board.rate_hz, abs=1)
    latency_ms = np.array([(r["board_host_time_ns"] - r["t_ns"]) * 1e-6 for r in steps])
    assert latency_ms.min() >= cfg.twin.clocks.usb_latency_min_ms - 1e-6
    assert latency_ms.max() <= 2 * cfg.twin.clocks.usb_latency_max_ms  # ordering may hold back
    # Motor Realtime Tick (ms) wraps at 32767.
    assert 0 <= rig.motors.read_state().device_time_ms <= 32767


def test_clocks_off_means_true_times() -> None:
    rig = started_rig(twin_config(9, **QUIET))
    rig.clock.advance_s(0.1)
    samples = rig.board.read()
    truth = [r for r in rig.truth() if r["source"] == "step"]
    assert [s.host_time_ns for s in samples] == [r["t_ns"] for r in truth]
    assert samples[1].device_time_us - samples[0].device_time_us == 5000


def _centroid(img: np.ndarray, bgr: list[int]) -> tuple[float, float] | None:
    c = np.asarray(bgr, dtype=int)
    mask = cv2.inRange(img, np.clip(c - 30, 0, 255), np.clip(c + 30, 0, 255))
    m = cv2.moments(mask, binaryImage=True)
    return None if m["m00"] < 10 else (m["m10"] / m["m00"], m["m01"] / m["m00"])


def test_frames_decode_and_markers_sit_at_the_projected_truth() -> None:
    cfg = twin_config(4, **FAST_CAMERA, **NO_EVENTS)
    rig = make_twin_rig(cfg)
    res = run_sweep(rig, [0.0, 60.0, 120.0], dwell_s=0.4, control_hz=50, read_camera=True)
    truth = {r["frame_index"]: r for r in res.truth if r["source"] == "frame"}
    cal = rig.camera.calibration()
    assert (cal.width, cal.height) == (1280, 720) and cal.matrix[0, 0] == cfg.camera.fx
    errors = []
    for frame in res.frames[::6]:
        assert frame.encoding == "jpeg"
        img = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (720, 1280, 3)
        for name in MARKERS:
            found = _centroid(img, getattr(cfg.markers, name).bgr)
            assert found is not None, name
            errors.append(np.hypot(*np.subtract(found, truth[frame.index]["markers_px"][name])))
    assert np.max(errors) < 1.0
    # Frames come in order, device times in us from the camera's start, ~33.3 ms apart.
    dev = np.array([f.device_time_us for f in res.frames])
    assert np.all(np.diff([f.index for f in res.frames]) == 1)
    assert np.median(np.diff(dev)) == pytest.approx(1e6 / cfg.camera.fps, abs=2)
    assert dev[0] < 1e5


def _sampling_factors(jpeg: bytes) -> list[tuple[int, int]]:
    """``(h, v)`` sampling factors of each component, from the baseline frame header (SOF0)."""
    sof = jpeg.find(b"\xff\xc0")
    n = jpeg[sof + 9]
    return [(jpeg[sof + 11 + 3 * i] >> 4, jpeg[sof + 11 + 3 * i] & 15) for i in range(n)]


@pytest.mark.parametrize("sampling", ["4:2:2", "4:2:0"])
def test_frames_have_the_kinects_chroma_sampling(sampling: str) -> None:
    # The Azure Kinect's MJPG is 4:2:2 (full vertical chroma resolution); 4:2:0 stays selectable.
    cfg = twin_config(2, **FAST_CAMERA, **NO_EVENTS, twin__camera__chroma_subsampling=sampling)
    assert load_rig_config("twin").twin.camera.chroma_subsampling == "4:2:2"
    rig = started_rig(cfg, camera=True)
    rig.motors.write_goal_mm(4.0, 6.0)
    rig.clock.advance_s(0.2)
    frame = rig.camera.read(timeout_s=0)
    luma = {"4:2:2": (2, 1), "4:2:0": (2, 2)}[sampling]
    assert _sampling_factors(frame.data) == [luma, (1, 1), (1, 1)]
    renderer = rig.camera.renderer  # the spliced tiles are still a full encode, byte for byte
    assert frame.data == renderer.jpeg.encode(renderer.render_full(rig.camera.last_scene))


def test_occlusions_and_exits_hide_markers() -> None:
    over = {"twin__camera__occlusion_probability": 0.5, "twin__camera__exit_probability": 0.3}
    cfg = twin_config(5, **FAST_CAMERA, **over)
    res = run_sweep(make_twin_rig(cfg), [30.0], dwell_s=1.0, control_hz=50, read_camera=True)
    truth = {r["frame_index"]: r for r in res.truth if r["source"] == "frame"}
    hidden = 0
    for frame in res.frames:
        img = cv2.imdecode(np.frombuffer(frame.data, np.uint8), cv2.IMREAD_COLOR)
        for name, visible in truth[frame.index]["markers_visible"].items():
            if not visible:
                hidden += 1
                assert _centroid(img, getattr(cfg.markers, name).bgr) is None, name
    assert hidden > 5


@pytest.fixture
def config_copy(tmp_path: Path) -> Path:
    shutil.copytree(CONFIG_DIR, tmp_path / "configs")
    return tmp_path / "configs"


@pytest.mark.parametrize(
    ("file", "old", "new", "message"),
    [
        ("common", "  tip: {bgr: [200, 40, 200], radius_mm: 3.0}\n", "",
         r"rig\.markers\.tip: missing"),
        ("twin", "board_drift_ppm: [2000.0, 5000.0]", "board_drift_ppm: [5000.0, 2000.0]",
         r"rig\.twin\.clocks\.board_drift_ppm: range min"),
        ("twin", "{dip: 12.0, pip: 14.5", "{dip: -12.0, pip: 14.5",
         r"rig\.twin\.finger\.joint_stiffness_nmm_per_rad\.dip: must be > 0"),
        # The links' weight loads the statics and the dynamics: no link weighs nothing or less.
        ("common", "middle: 5.1, distal: 4.6}", "middle: 5.1, distal: -4.6}",
         r"rig\.finger\.link_masses_g\.distal: must be > 0, got -4\.6$"),
        ("common", "{metacarpal: 10.2,", "{metacarpal: 0.0,",
         r"rig\.finger\.link_masses_g\.metacarpal: must be > 0, got 0\.0$"),
        ("twin", "background_bgr: [150, 155, 160]", "background_bgr: [150, 155]",
         r"rig\.twin\.camera\.background_bgr"),
        ("twin", "usb_latency_mean_ms: 0.6", "usb_latency_mean_ms: 9.0",
         r"rig\.twin\.clocks\.usb_latency_mean_ms"),
    ],
)  # fmt: skip
def test_bad_config_fails_naming_the_key(
    config_copy: Path, file: str, old: str, new: str, message: str
) -> None:
    path = config_copy / f"rig/{file}.yaml"
    text = path.read_text()
    assert old in text, f"fixture out of date: {old!r}"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=message):
        load_rig_config("twin", config_copy)


def test_the_twin_needs_its_sim_block() -> None:
    with pytest.raises(TypeError, match=r"rig\.twin"):
        make_twin_rig(load_rig_config("hardware"))


def test_ticks_round_trip_used_by_the_protocols() -> None:
    assert float(mm_from_ticks(ticks_from_mm(3.0))) == pytest.approx(3.0)


def test_tiled_frames_equal_a_full_encode_byte_for_byte() -> None:
    over = {"twin__camera__blur_probability": 1.0, "twin__camera__occlusion_probability": 0.5}
    rig = started_rig(twin_config(6, **FAST_CAMERA, **over), camera=True)
    rig.motors.write_goal_mm(4.0, 6.0)  # move, so the blur has a direction
    checked = 0
    for _ in range(6):
        rig.clock.advance_s(0.1)
        while (frame := rig.camera.read(timeout_s=0)) is not None:
            renderer = rig.camera.renderer
            full = renderer.jpeg.encode(renderer.render_full(rig.camera.last_scene))
            assert frame.data == full
            checked += 1
    assert checked >= 12


def test_sim_clock_only_moves_forward() -> None:
    rig = make_twin_rig(twin_config(0))
    t0 = rig.clock.now_ns()
    rig.clock.sleep_until_ns(t0 - 5)
    assert rig.clock.now_ns() == t0
    rig.clock.sleep_until_ns(t0 + 7)
    assert rig.clock.now_ns() == t0 + 7


def test_the_composed_hydra_config_builds_a_twin_and_switches_effects() -> None:
    from pipeline.config import compose, validate_config

    typed = validate_config(compose(["rig.seed=5", "rig.twin.optics.enabled=false"]))
    assert typed.rig.twin.optics.enabled is False
    rig = started_rig(typed.rig)
    rig.clock.advance_s(0.1)
    assert all(r["transmission_fibre"] == 1.0 for r in rig.truth() if r["source"] == "step")
    with pytest.raises(Exception, match=r"rig\.twin\.optics\.bogus"):
        compose(["rig.twin.optics.bogus=1"])
    with pytest.raises(ConfigError, match=r"rig\.twin\.optics\.bogus: unknown key"):
        validate_config(compose(["+rig.twin.optics.bogus=1"]))
    with pytest.raises(ConfigError, match=r"rig\.twin\.contact\.load_cell_noise_n: must be >= 0"):
        validate_config(compose(["rig.twin.contact.load_cell_noise_n=-0.1"]))


def test_polling_cadence_does_not_change_the_board_stream() -> None:
    streams = []
    for polls_per_s in (10, 100):
        rig = started_rig(twin_config(8))
        rig.motors.write_goal_mm(2.0, 3.0)
        samples = []
        for _ in range(polls_per_s):  # one simulated second
            rig.clock.advance_s(1.0 / polls_per_s)
            rig.motors.read_state()
            samples += rig.board.read()
        streams.append(samples)
    n = min(len(s) for s in streams)
    assert n > 180 and streams[0][:n] == streams[1][:n]
