"""The composed configuration: typed schemas in Hydra's ConfigStore, validation, and compose.

``configs/config.yaml`` starts its defaults list with ``fibercal_schema``, the :class:`Config`
dataclass stored here, so every group file is merged into a typed node: a wrong type or an
unknown key fails at compose time naming the key, and :func:`validate_config` then checks the
declared bounds before any stage starts work. See docs/pipeline.md (configs).
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from pipeline.dataset import TARGETS as DATASET_TARGETS
from pipeline.tactile.settings import TactileSettings
from rig.config import (
    CONFIG_DIR,
    RANGE,
    ConfigError,
    RigConfig,
    from_dict,
    validate,
)
from rig.features import LOAD_TAU_S, PRIOR_KINDS, prior_inputs
from rig.twin.config import TwinConfig

__all__ = [
    "CONFIG_DIR",
    "Config",
    "ConfigError",
    "ControllerConfig",
    "ValidationConfig",
    "compose",
    "register_configs",
    "validate_config",
]


@dataclass
class RigSchema(RigConfig):
    """:class:`rig.config.RigConfig` with the twin's parameters typed."""

    twin: TwinConfig | None = None


@dataclass
class PhaseConfig:
    """One phase of a motion protocol; ``kind`` picks which fields matter."""

    kind: str = field(
        metadata={"choices": ("rest", "sweep", "random", "press", "calibrate", "touch")}
    )
    #: Rest and random phases: how long; sweeps and presses derive theirs from the motion.
    duration_s: float = field(default=0.0, metadata={"ge": 0.0})
    #: Sweep: total-angle range, step and cycles; dwell at each step.
    total_deg: list[float] = field(default_factory=lambda: [0.0, 120.0], metadata=RANGE)
    step_deg: float = field(default=5.0, metadata={"gt": 0.0})
    cycles: int = field(default=1, metadata={"ge": 1})
    dwell_s: float = field(default=0.5, metadata={"ge": 0.0})
    #: Time to ramp from one setpoint to the next (motors follow at their profile velocity).
    move_s: float = field(default=1.0, metadata={"gt": 0.0})
    #: Random: number of postures.
    n_postures: int = field(default=20, metadata={"ge": 1})
    #: Press: postures (MCP angle, deg), surfaces, stage depth and loading frequencies.
    mcp_deg: list[float] = field(default_factory=lambda: [0.0, 10.0, 30.0])
    surfaces: list[str] = field(default_factory=lambda: ["soft", "hard"])
    depth_mm: list[float] = field(default_factory=lambda: [0.0, 4.0], metadata=RANGE)
    frequencies_hz: list[float] = field(default_factory=lambda: [0.04, 0.1, 0.2])


@dataclass
class ProtocolConfig:
    """A motion protocol: data, not code (``configs/protocol/*.yaml``)."""

    name: str
    phases: list[PhaseConfig]
    #: Start the session with the session-calibration routine (a rest, then a slow close and
    #: release, ``pipeline.calibrate``) before the protocol's own phases.
    calibrate: bool = False
    #: Length of that routine, rest included, s.
    calibrate_s: float = field(default=16.0, metadata={"ge": 5.0, "le": 60.0})
    #: With ``calibrate``: the routine is the rest and a touch of the stage's pad at each of
    #: ``touch_total_deg`` (commanded total flexion, deg) instead of the close and release
    #: (``pipeline.calibrate labels=touch``; docs/session_calibration.md).
    touch: bool = False
    touch_total_deg: list[float] = field(default_factory=lambda: [0.0, 50.0, 75.0, 95.0])

    def __validate__(self, path: str) -> None:
        if not self.phases or self.phases[0].kind != "rest":
            raise ConfigError(f"{path}.phases[0]: every session starts with a rest phase (for I0)")
        if self.touch and not self.calibrate:
            raise ConfigError(
                f"{path}.touch: the touch routine is a calibrate routine (calibrate=true)"
            )
        if self.touch and not self.touch_total_deg:
            raise ConfigError(f"{path}.touch_total_deg: the touch routine needs a posture")


#: The widest hue range a marker may have: half the hue circle (OpenCV hues, 0-179).
HUE_SPAN_MAX = 90.0


@dataclass
class MarkerThreshold:
    """HSV thresholds of one marker (OpenCV ranges: H 0-179, S and V 0-255).

    ``hue`` is ``[lo, hi]`` in 0-179; ``lo > hi`` means the range wraps through red, e.g.
    ``[170, 10]`` selects 170-179 and 0-10. ``sat`` and ``val`` are ordinary ranges (min <= max).
    """

    #: Not a plain RANGE: lo > hi is allowed and means wrap (checked in ``__validate__``).
    hue: list[float]
    sat: list[float] = field(metadata=RANGE)
    val: list[float] = field(metadata=RANGE)

    def __validate__(self, path: str) -> None:
        if not isinstance(self.hue, list | tuple) or len(self.hue) != 2:
            raise ConfigError(f"{path}.hue: must be a [lo, hi] pair, got {self.hue!r}")
        if not all(0 <= float(h) <= 179 for h in self.hue):
            raise ConfigError(f"{path}.hue: must lie in 0-179, got {list(self.hue)}")
        for key in ("sat", "val"):
            rng = getattr(self, key)
            if not all(0 <= float(v) <= 255 for v in rng):
                raise ConfigError(f"{path}.{key}: must lie in 0-255, got {list(rng)}")


@dataclass
class MarkersConfig:
    """Colour-marker detection (``configs/markers/*.yaml``); pixel sizes are at full resolution."""

    base: MarkerThreshold
    mcp: MarkerThreshold
    pip: MarkerThreshold
    dip: MarkerThreshold
    tip: MarkerThreshold
    min_area_px: float = field(default=20.0, metadata={"gt": 0.0})
    max_area_px: float = field(default=5000.0, metadata={"gt": 0.0})
    #: Blob area over the area of the circle spanning its bounding box (1 for a disc).
    min_circularity: float = field(default=0.6, metadata={"ge": 0.0, "le": 1.0})
    morph_kernel_px: int = field(default=3, metadata={"ge": 1})
    roi_margin_px: int = field(default=40, metadata={"ge": 0})
    #: +1: flexion bends the finger towards image +y (down) when it points towards +x (right),
    #: i.e. a positive 2-D cross product of consecutive link vectors in y-down pixels; -1: mirror.
    flexion_sign: int = field(default=1, metadata={"choices": (1, -1)})
    #: JPEG frames are decoded at 1/decode_scale resolution (IMREAD_REDUCED_COLOR_2/4/8).
    decode_scale: int = field(default=2, metadata={"choices": (1, 2, 4, 8)})
    #: A second candidate blob scoring >= this fraction of the best makes the marker ambiguous.
    ambiguity_ratio: float = field(default=0.5, metadata={"gt": 0.0, "le": 1.0})
    #: Angles further than this outside the hard stops are flagged implausible.
    angle_margin_deg: float = field(default=5.0, metadata={"ge": 0.0})
    #: Chroma (max - min of B, G, R) above the local background below which a pixel carries no
    #: weight in the sub-pixel centroid.
    chroma_floor: float = field(default=8.0, metadata={"ge": 0.0})

    def __validate__(self, path: str) -> None:
        if self.min_area_px > self.max_area_px:
            raise ConfigError(
                f"{path}.min_area_px: {self.min_area_px} is greater than max_area_px "
                f"{self.max_area_px}"
            )
        self._check_hues(path)

    def _check_hues(self, path: str) -> None:
        """No marker's hue range spans more than half the hue circle: a range written
        backwards (``[70, 50]`` for ``[50, 70]`` wraps over 160 of 180 hues) takes in the
        other markers' colours and leaves every frame ambiguous, labelled nowhere."""

        def inside(h: float, lo: float, hi: float) -> bool:
            return lo <= h <= hi if lo <= hi else (h >= lo or h <= hi)

        def centre(lo: float, hi: float) -> float:
            return (lo + hi) / 2 if lo <= hi else ((lo + hi + 180) / 2) % 180

        names = ("base", "mcp", "pip", "dip", "tip")
        for name in names:
            lo, hi = (float(h) for h in getattr(self, name).hue)
            span = hi - lo if lo <= hi else 180 - lo + hi
            if span <= HUE_SPAN_MAX:
                continue
            others = [
                n for n in names if n != name and inside(centre(*getattr(self, n).hue), lo, hi)
            ]
            raise ConfigError(
                f"{path}.{name}.hue: [{lo:g}, {hi:g}] spans {span:g} of 180 hues "
                f"(lo > hi wraps through red), taking in the colour of "
                f"{', '.join(others) or 'other markers'}; reversed? [{hi:g}, {lo:g}] "
                "(`make markers-tune` shows the masks)"
            )


@dataclass
class ModelConfig:
    """What to learn and how (``configs/model/*.yaml``)."""

    name: str
    features: list[str]
    targets: list[str]
    hidden_units: int = field(default=15, metadata={"ge": 0})
    n_restarts: int = field(default=4, metadata={"ge": 1})
    epochs: int = field(default=1000, metadata={"ge": 1})
    mu: float = field(default=0.005, metadata={"gt": 0.0})
    mu_max: float = field(default=1e10, metadata={"gt": 0.0})
    min_grad: float = field(default=1e-7, metadata={"gt": 0.0})
    #: Train on every k-th row of a fold (30 Hz frames in a dwell are near duplicates; 1 = all).
    train_stride: int = field(default=1, metadata={"ge": 1})
    #: What the network corrects: ``none`` (it predicts the target), ``kinematics`` (it
    #: predicts the target minus the nominal tendon-kinematics estimate; angle targets only) or
    #: ``kinematics_stretch`` (the same on the travels less each tendon's stretch; the stretch
    #: features must then be inputs).
    prior: str = field(default="none", metadata={"choices": PRIOR_KINDS})
    #: How much of the learned correction an unseen session gets (``pipeline.train.
    #: session_shift``): the weight whose error on the other held-out sessions is lowest after
    #: their ``camera`` routine (the daily path), or ``uncalibrated``, before any routine.
    correction_weight_by: str = field(
        default="camera", metadata={"choices": ("camera", "uncalibrated")}
    )
    #: Per-target overrides of ``features``, ``hidden_units``, ``n_restarts``, ``epochs``,
    #: ``train_stride``, e.g. ``{force_n: {features: [...]}}``.
    per_target: dict[str, Any] = field(default_factory=dict)

    def __validate__(self, path: str) -> None:
        if not self.features:
            raise ConfigError(f"{path}.features: at least one input is needed")
        if not self.targets:
            raise ConfigError(f"{path}.targets: at least one target is needed")
        allowed = {"features", "hidden_units", "n_restarts", "epochs", "train_stride", "prior"}
        for target, opts in self.per_target.items():
            # Any known target may have options, so narrowing `targets` needs no other edit.
            if target not in DATASET_TARGETS:
                raise ConfigError(
                    f"{path}.per_target.{target}: not a target "
                    f"(known: {', '.join(DATASET_TARGETS)})"
                )
            unknown = sorted(set(opts or {}) - allowed)
            if unknown:
                raise ConfigError(
                    f"{path}.per_target.{target}.{unknown[0]}: unknown key "
                    f"(known: {', '.join(sorted(allowed))})"
                )
        for target in self.targets:
            opts = self.for_target(target)
            if opts["prior"] not in PRIOR_KINDS:
                raise ConfigError(
                    f"{path}.per_target.{target}.prior: {opts['prior']!r} is not one of "
                    f"{', '.join(PRIOR_KINDS)}"
                )
            missing = [c for c in prior_inputs(opts["prior"], target) if c not in opts["features"]]
            if missing:
                where = f"{path}.per_target.{target}" if target in self.per_target else path
                raise ConfigError(
                    f"{where}.features: prior {opts['prior']!r} of {target} needs input "
                    f"{missing[0]!r} (the live estimator checks it like any other input)"
                )

    def for_target(self, target: str) -> dict[str, Any]:
        """Features and training options of one target (``per_target`` over the defaults)."""
        opts = {
            "features": list(self.features),
            "hidden_units": self.hidden_units,
            "n_restarts": self.n_restarts,
            "epochs": self.epochs,
            "train_stride": self.train_stride,
            "prior": self.prior,
        }
        opts.update(self.per_target.get(target) or {})
        opts["features"] = list(opts["features"])
        return opts


@dataclass
class SplitConfig:
    """How rows are divided for training and testing (``configs/split/*.yaml``)."""

    #: ``both`` makes the random fold and the leave-one-session-out folds in one run.
    kind: str = field(metadata={"choices": ("random", "loso", "both")})
    train_fraction: float = field(default=0.7, metadata={"gt": 0.0, "le": 1.0})
    seed: int = 0


@dataclass
class PathsConfig:
    """Where each stage reads and writes, relative to the project root."""

    raw: str = "data/raw"
    interim: str = "data/interim"
    processed: str = "data/processed"
    outputs: str = "outputs"
    reports: str = "reports"
    models: str = "models"
    #: Recordings holding only a calibration routine (``raw/``, ``interim/``, ``processed/``
    #: below it), apart from the sessions so training never reads them.
    routines: str = "data/routines"
    #: Sessions recorded for use (``make session``), one folder each: never read by training
    #: unless promoted (``promote=true``).
    sessions: str = "data/sessions"


@dataclass
class CaptureConfig:
    """The capture stage (``capture:`` in ``configs/config.yaml``)."""

    #: Progress bar of simulated or recorded seconds (off when sessions record in parallel).
    progress: bool = True
    #: On the twin, pace the loop on the wall clock (simulated time = real time), as the rig
    #: runs: for watching it live, and for timing the loop. Hardware always runs in real time.
    realtime: bool = False


@dataclass
class LiveConfig:
    """The live view (``live:`` in ``configs/config.yaml``; :mod:`pipeline.live`, docs/live.md).

    While capture, a controller or calibrate runs, its streams go out over foxglove-sdk's
    WebSocket server to Foxglove (``ws://<host>:<port>``), off the loop's thread.
    """

    enabled: bool = False
    #: ``127.0.0.1``: this machine only; ``0.0.0.0``: every interface.
    host: str = "127.0.0.1"
    #: A port in use: a warning names it and the view serves on a free port instead; 0: any
    #: free port.
    port: int = field(default=8765, metadata={"ge": 0, "le": 65535})
    #: Annotated camera frames (markers and joint angles drawn) per second, at most.
    image_hz: float = field(default=10.0, metadata={"gt": 0.0, "le": 120.0})
    #: Messages waiting for the publisher thread; beyond this the oldest is dropped (counted).
    queue_size: int = field(default=8192, metadata={"ge": 16})
    #: Messages foxglove-sdk holds per client; a slow client loses its oldest beyond this.
    client_backlog: int = field(default=1024, metadata={"ge": 16})
    #: Capture: estimates from the newest exported models under ``paths.models`` (if any).
    estimates: bool = True
    #: Wait up to this long for a client to subscribe before the run starts (0: do not wait).
    wait_for_client_s: float = field(default=0.0, metadata={"ge": 0.0})

    def __validate__(self, path: str) -> None:
        if not self.host.strip():
            raise ConfigError(f"{path}.host: must name an interface, got {self.host!r}")


@dataclass
class ExtractConfig:
    """The extract stage (``extract:`` in ``configs/config.yaml``)."""

    #: Worker processes for marker detection.
    n_jobs: int = field(default=2, metadata={"ge": 1})
    #: Frames per worker task; each chunk starts its ROI tracker afresh.
    chunk_size: int = field(default=128, metadata={"ge": 1})
    #: A recording with fewer frames than this is refused.
    min_frames: int = field(default=10, metadata={"ge": 1})
    progress: bool = True
    #: A k4arecorder ``.mkv`` to label alone instead of sessions (a first look at a setup).
    mkv: str | None = None


@dataclass
class GapToleranceS:
    """Largest spacing of two samples a stream is interpolated across, per stream, s."""

    board: float = field(default=0.05, metadata={"gt": 0.0})
    motors: float = field(default=0.1, metadata={"gt": 0.0})
    stage: float = field(default=0.2, metadata={"gt": 0.0})


@dataclass
class AlignConfig:
    """The align stage (``align:`` in ``configs/config.yaml``): clock-fit and gap tolerances."""

    #: A recording with fewer camera frames than this is refused.
    min_frames: int = field(default=10, metadata={"ge": 2})
    #: Windows whose minima trace each clock's lower envelope, device s.
    window_s: float = field(default=1.0, metadata={"gt": 0.0})
    #: Device-vs-host disagreement of one step beyond which a device clock was reset, ms.
    reset_tolerance_ms: float = field(default=20.0, metadata={"gt": 0.0})
    #: Largest plausible oscillator error, ppm (the Uno's resonator is thousands off).
    max_drift_ppm: float = field(default=20000.0, metadata={"gt": 0.0})
    #: A clock whose receive times scatter more than this (p99) above its envelope is refused.
    max_residual_ms: float = field(default=50.0, metadata={"gt": 0.0})
    #: More resets than this means the timestamps are garbage, not resets.
    max_resets: int = field(default=10, metadata={"ge": 0})
    max_gap_s: GapToleranceS = field(default_factory=GapToleranceS)
    #: I0 and the rest ticks come from this last fraction of the first rest phase (the start may
    #: still carry the move to rest).
    rest_tail_fraction: float = field(default=0.5, metadata={"gt": 0.0, "le": 1.0})
    #: Write ``<session>.clocks.png`` beside the report.
    plot: bool = True
    #: Flexor tension behind ``flexor_stretch_mm``: ``present_load`` (the XL430's current-based
    #: estimate) or ``load_cell`` (the tendon's HT 5 kg cell where the board has it, present
    #: load where a sample lacks it).
    tension_source: str = field(
        default="present_load", metadata={"choices": ("present_load", "load_cell")}
    )
    #: Time constant of the causal low-pass the motors' present loads pass, at their own rate,
    #: before the stretch features (``rig.features.smooth_loads``; the live front end applies
    #: the same, from the artifact), s; 0 leaves them as read.
    load_tau_s: float = field(default=LOAD_TAU_S, metadata={"ge": 0.0, "le": 1.0})


@dataclass
class ControllerConfig:
    """A closed-loop controller (``configs/controller/*.yaml``, ``controller=<name>``).

    ``module`` names a module under ``rig.controllers`` exposing
    ``run_closed_loop(params, rig_cfg, seed) -> ControlRun``; ``params`` is handed to it as a
    plain dict, and the controller types and checks it (naming ``controller.params.<key>``).
    """

    name: str
    module: str
    params: dict[str, Any] = field(default_factory=dict)

    def __validate__(self, path: str) -> None:
        if not all(part.isidentifier() for part in self.module.split(".")):
            raise ConfigError(
                f"{path}.module: must be a module name under rig.controllers (e.g. "
                f"chain.computed_torque), got {self.module!r}"
            )
        if not self.name or any(c in self.name for c in "/\\") or self.name.startswith("."):
            raise ConfigError(f"{path}.name: {self.name!r} is not a plain name")


@dataclass
class ExportConfig:
    """``make export``: which training run and fold become ``models/<target>/<version>/``.

    The validity rules are recorded in each artifact and applied by :mod:`rig.estimator`.
    """

    #: Run name under ``paths.outputs`` (or a path); ``None``: the newest run there.
    run: str | None = None
    #: Targets to export; ``None``: every target of the run.
    targets: list[str] | None = None
    #: The fold whose networks are exported (``deploy`` is trained on every row).
    fold: str = "deploy"
    #: Write a new version even when the newest one came from the very same files.
    force: bool = False
    #: Margin around each input's training range, as a fraction of the range, inside which an
    #: estimate is still valid (its std widened).
    range_margin_fraction: float = field(default=0.05, metadata={"ge": 0.0})
    #: Std factor per half-span outside the training range: std * (1 + k * excess).
    std_widen_per_unit: float = field(default=10.0, metadata={"ge": 0.0})
    #: Inputs older than this make an estimate invalid (20 board samples at 200 Hz).
    stale_after_s: float = field(default=0.1, metadata={"gt": 0.0})


@dataclass
class ModelsConfig:
    """``make models`` (docs/artifacts.md): neither set lists every version."""

    #: One version in detail: ``<target>``, ``<target>/<version>`` or a version folder.
    show: str | None = None
    #: Two versions side by side; a second reference without ``/`` is the first's target.
    compare: list[str] | None = None


@dataclass
class TrainConfig:
    """How ``make train`` schedules its fits (``train:`` in ``configs/config.yaml``)."""

    #: Fits run in this many worker processes (joblib); each fit uses ``n_threads`` threads.
    n_jobs: int = field(default=2, metadata={"ge": 1})
    n_threads: int = field(default=1, metadata={"ge": 1})
    #: Progress bars (epoch, F, gamma, mu of every fit).
    progress: bool = True


@dataclass
class EvaluateConfig:
    """What ``make evaluate`` computes (``evaluate:`` in ``configs/config.yaml``)."""

    #: Baselines fitted on the run's folds: seed, linear, kinematics, gp, mlp.
    baselines: list[str] = field(
        default_factory=lambda: ["thesis", "linear", "kinematics", "gp", "mlp"]
    )
    #: Targets the costly baselines (gp, mlp) are fitted for; the cheap ones cover every target.
    costly_targets: list[str] = field(default_factory=lambda: ["theta_total_deg", "force_n"])
    #: The Gaussian process is fitted on at most this many training rows (drawn at random).
    gp_max_rows: int = field(default=200, metadata={"ge": 10})
    #: MLPRegressor: L2 penalties tried by cross-validation, hidden layer size, row cap.
    mlp_alphas: list[float] = field(default_factory=lambda: [1e-4, 1e-2, 1.0])
    mlp_hidden_units: int = field(default=15, metadata={"ge": 1})
    mlp_max_rows: int = field(default=600, metadata={"ge": 10})
    mlp_cv_folds: int = field(default=3, metadata={"ge": 2})
    #: The thesis recipe on the thesis's own three protocols (one session, three pooled, unseen).
    thesis_protocols: bool = True
    #: Epoch cap of the thesis recipe; 0 keeps the recipe's own (configs/model/thesis.yaml).
    thesis_epochs: int = field(default=0, metadata={"ge": 0})
    n_jobs: int = field(default=2, metadata={"ge": 1})
    plots: bool = True
    seed: int = 0
    #: Reuse baseline fits of identical estimator and data (``<paths.outputs>/.baseline-cache``).
    cache: bool = True


@dataclass
class CameraIntrinsicsConfig:
    """``make camera-intrinsics``: a UVC camera's intrinsics from views of a printed pattern
    (``camera_intrinsics:`` in ``configs/config.yaml``; docs/hardware.md)."""

    #: ``camera``: views grabbed from ``rig.hardware.uvc``'s camera; else a folder of JPEG frames
    #: or a video file (MJPG at the camera's size) of the same views.
    source: str = "camera"
    #: ``chessboard`` (OpenCV's sector-based corner finder) or ``charuco`` (a ChArUco board).
    pattern: str = field(default="chessboard", metadata={"choices": ("chessboard", "charuco")})
    #: Chessboard: inner corners per row and per column; ChArUco: squares per row and column.
    pattern_size: list[int] = field(default_factory=lambda: [9, 6])
    #: Side of one printed square, mm (measure the print).
    square_mm: float = field(default=25.0, metadata={"gt": 0.0})
    #: ChArUco: side of one printed marker, mm; and its ArUco dictionary.
    marker_mm: float = field(default=18.0, metadata={"gt": 0.0})
    aruco_dictionary: str = "DICT_4X4_50"
    #: Views with the pattern found that the fit takes (from the camera: grabbed one per
    #: ``grab_interval_s`` while the board is moved, for at most ``max_wait_s``).
    views: int = field(default=20, metadata={"ge": 3})
    grab_interval_s: float = field(default=1.0, metadata={"gt": 0.0})
    max_wait_s: float = field(default=120.0, metadata={"gt": 0.0})
    #: A fit whose reprojection error (RMS over every corner) is above this is refused, px.
    max_rms_px: float = field(default=1.0, metadata={"gt": 0.0})


@dataclass
class MarkersTuneConfig:
    """``make markers-tune``: one frame's marker masks and detections, to set the thresholds
    (``markers_tune:`` in ``configs/config.yaml``; docs/pipeline.md)."""

    #: A JPEG or PNG, or a recording (a k4arecorder ``.mkv``, a session's ``.mcap``).
    image: str | None = None
    #: The recording's frame index (an image has only frame 0).
    frame: int = field(default=0, metadata={"ge": 0})
    #: The tuning sheet (PNG); ``None``: ``outputs/markers-tune/<image stem>[-<frame>].png``.
    out_path: str | None = None


@dataclass
class MarkersGrabConfig:
    """``make markers-grab``: one frame from the configured camera, for markers-tune
    (``markers_grab:`` in ``configs/config.yaml``; docs/pipeline.md)."""

    #: The image written: the camera's own JPEG for ``.jpg``, else pixels in its format.
    out_path: str = "outputs/markers-grab/frame.jpg"
    #: Frames passed over before the one written.
    skip: int = field(default=0, metadata={"ge": 0})


@dataclass
class MarkersPhotosConfig:
    """``make markers-photos``: marker candidates on photographs without markers
    (``markers_photos:`` in ``configs/config.yaml``; docs/pipeline.md)."""

    #: JPEG frames read beside scikit-image's photographs (a frame grabbed from the rig, say).
    images: list[str] = field(default_factory=list)


@dataclass
class ValidationConfig:
    """What the doors of train, evaluate, export, calibrate and align refuse in a table
    (``validation:`` in ``configs/config.yaml``; :mod:`pipeline.validation`).

    Each ``allow_*`` turns one kind of refusal into a warning naming the same session, row and
    column; the ranges themselves are the rig's (``configs/rig``).
    """

    #: Labels outside the joint stops, readings outside the travel, force or voltage range,
    #: or a reading that is not finite.
    allow_out_of_range: bool = False
    #: A camera label whose total is not DIP + PIP + MCP (``rig.camera.label_sum_tolerance_deg``).
    allow_label_sum_mismatch: bool = False
    #: A row equal to another in every column but its frame number.
    allow_duplicate_rows: bool = False
    #: A session in which a tendon travel or the light never changes.
    allow_constant_inputs: bool = False
    #: A session with fewer rows than ``min_rows``.
    allow_few_rows: bool = False
    #: A session without one camera-labelled frame, when angles are trained.
    allow_unlabelled: bool = False
    #: A session whose recording was cut short (its align report's ``truncated``): train.
    allow_truncated: bool = False
    #: Rows a session needs at least.
    min_rows: int = field(default=10, metadata={"ge": 1})


@dataclass
class Config:
    """Everything a stage sees, composed from ``configs/``."""

    rig: RigSchema
    protocol: ProtocolConfig
    markers: MarkersConfig
    model: ModelConfig
    split: SplitConfig
    paths: PathsConfig = field(default_factory=PathsConfig)
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    extract: ExtractConfig = field(default_factory=ExtractConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    #: One session name, or ``None`` for every session under ``paths.raw``.
    session: str | None = None
    overwrite: bool = False
    #: Sessions the default data set is made of (``make all``).
    sessions: list[str] = field(default_factory=list)
    #: The protocol the default sessions record (``configs/protocol/<name>.yaml``).
    sessions_protocol: str = "mixed"
    #: Whether the default sessions start with the session-calibration routine.
    sessions_calibrate: bool = True
    #: How many of the default sessions (the first; all when there are fewer) ``make all``
    #: records again with only the routine, once per length of ``routine_lengths_s``, for the
    #: evaluation's error against routine length (each recording has its session's seed, so
    #: its mounting).
    routine_sessions: int = 0
    #: The routine lengths (s) those recordings hold (``protocol.calibrate_s``'s bounds).
    routine_lengths_s: list[float] = field(default_factory=list)
    #: How many of the default sessions (the first) ``make all`` records again with only the
    #: touch routine (``protocol.touch``), for the evaluation's calibration by touch
    #: (``pipeline.evaluate.touch``); each recording has its session's seed, so its mounting.
    touch_sessions: int = field(default=0, metadata={"ge": 0})
    #: ``pipeline.calibrate``: the routine's labels, the Kinect's (``camera``) or ``none``.
    labels: str = field(default="camera", metadata={"choices": ("camera", "none", "touch")})
    #: ``make session``: after the routine, record ``protocol`` on the calibrated mounting
    #: (``protocol=<p>`` on its command line sets it).
    record_protocol: bool = False
    #: ``make session``: copy the named session into the training sessions (``paths.raw``,
    #: ``paths.interim``, ``paths.processed``) instead of recording one.
    promote: bool = False
    #: The controller ``make control`` runs (``controller=<name>``); none unless chosen.
    controller: ControllerConfig | None = None
    #: The tactile jobs' settings (``configs/tactile/``: ``tactile.tilt_fit``,
    #: ``tactile.stickslip``).
    tactile: TactileSettings | None = None
    export: ExportConfig = field(default_factory=ExportConfig)
    models: ModelsConfig = field(default_factory=ModelsConfig)
    #: Name of the training run: ``outputs/<run>/`` and ``reports/<run>/``.
    run: str = "run"
    train: TrainConfig = field(default_factory=TrainConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    camera_intrinsics: CameraIntrinsicsConfig = field(default_factory=CameraIntrinsicsConfig)
    markers_tune: MarkersTuneConfig = field(default_factory=MarkersTuneConfig)
    markers_grab: MarkersGrabConfig = field(default_factory=MarkersGrabConfig)
    markers_photos: MarkersPhotosConfig = field(default_factory=MarkersPhotosConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    #: Show the full traceback of a command-line error instead of one line (:mod:`pipeline.cli`).
    debug: bool = False


def register_configs() -> None:
    """Store the schema so ``configs/config.yaml`` can extend it (idempotent)."""
    ConfigStore.instance().store(name="fibercal_schema", node=Config)


register_configs()


def validate_config(cfg: DictConfig | dict[str, Any] | Config) -> Config:
    """Turn a composed config into typed dataclasses and check every declared bound.

    A :class:`Config` already typed is returned as it is, so every stage can take either.

    Parameters
    ----------
    cfg
        The composed config (Hydra's ``DictConfig``) or a plain nested dict.

    Raises
    ------
    ConfigError
        Naming the offending key.
    """
    if isinstance(cfg, Config):
        return cfg
    if isinstance(cfg, DictConfig):
        data = OmegaConf.to_container(cfg, resolve=True, throw_on_missing=False)
    else:
        data = cfg
    assert isinstance(data, dict)
    data = {k: v for k, v in data.items() if k != "hydra"}
    for key in ("rig", "protocol", "markers", "model", "split", "controller"):
        value = data.get(key)
        if isinstance(value, dict):
            missing = [k for k, v in value.items() if v == "???"]
            if missing:
                raise ConfigError(
                    f"{key}.{missing[0]}: missing (set it with {key}.{missing[0]}=...)"
                )
    typed = from_dict(Config, data, "")
    for key in ("rig", "protocol", "markers", "model", "split", "paths", "controller"):
        validate(getattr(typed, key), key)
    for key in (
        "extract", "align", "export", "train", "evaluate", "live", "validation", "tactile",
        "camera_intrinsics", "markers_tune", "markers_grab", "markers_photos",
    ):  # fmt: skip
        validate(getattr(typed, key), key)
    _check_routine_recordings(typed)
    return typed


def routine_sessions(cfg: Config) -> list[str]:
    """The default sessions ``make all`` records again per routine length."""
    return cfg.sessions[: cfg.routine_sessions] if cfg.routine_lengths_s else []


def _check_routine_recordings(cfg: Config) -> None:
    if cfg.routine_sessions < 0:
        raise ConfigError(f"routine_sessions: must be >= 0, got {cfg.routine_sessions}")
    bounds = next(f for f in fields(ProtocolConfig) if f.name == "calibrate_s").metadata
    for i, length_s in enumerate(cfg.routine_lengths_s):
        if not bounds["ge"] <= length_s <= bounds["le"]:
            raise ConfigError(
                f"routine_lengths_s[{i}]: must lie in {bounds['ge']:g}-{bounds['le']:g} s "
                f"(protocol.calibrate_s), got {length_s:g}"
            )


def compose(
    overrides: list[str] | None = None,
    config_dir: Path | str | None = None,
    *,
    return_hydra_config: bool = False,
) -> DictConfig:
    """Compose ``configs/config.yaml`` with overrides, outside ``@hydra.main`` (tests, notebooks).

    Hydra reads and merges every group file on each call, which the tests do hundreds of times. The
    merged config of the group choices is kept per process, keyed on the config folder's files
    (path, size, mtime) and those choices; the value overrides (``rig.seed=3``, ``paths.raw=...``)
    are then applied to a copy by Hydra's own override step, as Hydra applies them after the
    merge. The result is the config Hydra composes. The merge is kept pickled: unpickling gives a
    copy with every node, type and flag, in a fraction of what ``copy.deepcopy`` of the
    config costs.

    Examples
    --------
    >>> cfg = compose(["rig.seed=3"])
    >>> cfg.rig.seed
    3
    """
    folder = Path(config_dir or CONFIG_DIR).resolve()
    overrides = list(overrides or [])
    if return_hydra_config:  # the Hydra node records every override: no sharing
        return _hydra_compose(folder, overrides, return_hydra_config=True)
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(overrides=overrides)
    values = [o for o in parsed if _is_value_override(o, folder)]
    choices = [o.input_line for o in parsed if not _is_value_override(o, folder)]
    key = (str(folder), _config_files_stamp(folder), tuple(choices))
    base = _COMPOSED.get(key)
    if base is None:
        base = pickle.dumps(_hydra_compose(folder, choices))
        if len(_COMPOSED) >= 64:  # a notebook sweeping group choices: keep it bounded
            _COMPOSED.clear()
        _COMPOSED[key] = base
    cfg = pickle.loads(base)
    ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
    return cfg


#: Hydra's merge of the group files per (config folder, files stamp, group overrides), pickled.
_COMPOSED: dict[tuple[str, tuple[tuple[str, int, int], ...], tuple[str, ...]], bytes] = {}


def _hydra_compose(
    folder: Path, overrides: list[str], *, return_hydra_config: bool = False
) -> DictConfig:
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    # Inside a Hydra job (``make all`` composes each stage's config): the job's Hydra is set
    # aside for the compose and given back after it.
    job = GlobalHydra.instance().hydra
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(str(folder), version_base="1.3"):
            return hydra_compose(
                "config", overrides=overrides, return_hydra_config=return_hydra_config
            )
    finally:
        if job is not None:
            GlobalHydra.instance().clear()
            GlobalHydra.instance().initialize(job)


def _is_value_override(override: Any, folder: Path) -> bool:
    """Whether Hydra applies ``override`` to the merged config rather than to the defaults
    list: a plain ``key=value`` change whose key is no config group (Hydra's own test is
    ``group_exists``; a dotted key never names one). Anything else goes through Hydra whole."""
    from hydra.core.override_parser.types import OverrideType

    key = override.key_or_group
    if override.type != OverrideType.CHANGE or override.package is not None:
        return False
    if override.is_sweep_override() or key.startswith("hydra") or "/" in key:
        return False
    if "." in key:
        return True
    stored = ConfigStore.instance().repo.get(key)
    return not (folder / key).is_dir() and not isinstance(stored, dict)


def _config_files_stamp(folder: Path) -> tuple[tuple[str, int, int], ...]:
    """Every file under ``folder`` with its size and mtime: an edited config is merged anew."""
    out = []
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            st = path.stat()
            out.append((str(path.relative_to(folder)), st.st_size, st.st_mtime_ns))
    return tuple(out)
