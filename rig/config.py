"""Typed configuration of the rig: dataclasses, validation, and a numpy-free loader.

The numbers live once, in ``configs/rig/*.yaml``; these dataclasses give them types and bounds
(checked by :func:`validate`, which names the key). The pipeline registers them in Hydra
(``pipeline.config``); code on the rig reads the same YAML with :func:`load_rig_config`.
See docs/pipeline.md ("Configs") and docs/design.md §2 ("The rig's numbers").
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.schema import (
    RANGE,
    ConfigError,
    JointValues,
    PositiveJointValues,
    from_dict,
    nonneg,
    positive,
    validate,
)

#: Joint names in the order used everywhere (Table 6 rows: DIP theta1, PIP theta2, MCP theta3).
JOINTS: tuple[str, ...] = ("dip", "pip", "mcp")
#: The finger chain from the base to the tip, with the abduction joint first: the order of the
#: dynamics' ``q`` (the thesis's theta1..theta4). The same joints as :data:`JOINTS`.
CHAIN_JOINTS: tuple[str, ...] = ("abd", *JOINTS[::-1])

#: Marker names from the base of the finger to the tip.
MARKERS: tuple[str, ...] = ("base", "mcp", "pip", "dip", "tip")

#: Where the repository's configs live when the project is installed editable or run in place.
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


#: Devices of a hardware rig that can come from the twin (``hardware.twin_devices``).
TWIN_DEVICES = ("camera", "motors", "stage")
#: Drivers of a hardware rig's colour camera (``hardware.camera``).
CAMERA_DRIVERS = ("kinect", "uvc", "mkv", "orbbec")


@dataclass
class JointRangesDeg:
    """A ``[min, max]`` range in degrees for each joint."""

    dip: list[float] = field(metadata=RANGE)
    pip: list[float] = field(metadata=RANGE)
    mcp: list[float] = field(metadata=RANGE)

    def as_array_like(self) -> list[list[float]]:
        return [list(self.dip), list(self.pip), list(self.mcp)]


@dataclass
class LinkLengthsMm:
    """Phalanx lengths, base to tip (metacarpal carries the MCP joint at its distal end)."""

    metacarpal: float = field(metadata=positive())
    proximal: float = field(metadata=positive())
    middle: float = field(metadata=positive())
    distal: float = field(metadata=positive())

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.metacarpal, self.proximal, self.middle, self.distal)


@dataclass
class LinkMassesG:
    """Mass of each link, base to tip, in grams (the same links as :class:`LinkLengthsMm`)."""

    metacarpal: float = field(metadata=positive())
    proximal: float = field(metadata=positive())
    middle: float = field(metadata=positive())
    distal: float = field(metadata=positive())

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.metacarpal, self.proximal, self.middle, self.distal)


@dataclass
class TendonGeometry:
    """Table 6: flexor triangle sides ``a``, ``b``, rest angle ``phi``; extensor arc ``r``."""

    a_mm: PositiveJointValues
    b_mm: PositiveJointValues
    phi_deg: PositiveJointValues
    r_mm: PositiveJointValues


@dataclass
class TendonFibre:
    """The TPU fibre as a tendon (thesis ch. V 3): its section, length and tensile modulus.

    The modulus is the secant one of the tensile test, ``E(F)`` linear in the tension between
    the two ends of ``modulus_force_n`` and held beyond them (:mod:`rig.fibre`).
    """

    diameter_mm: float = field(metadata=positive())
    #: Length of each tendon under tension, motor to fingertip, mm.
    length_mm: float = field(metadata=positive())
    #: ``E`` at the low and the high end of ``modulus_force_n``, MPa.
    young_modulus_mpa: list[float]
    modulus_force_n: list[float] = field(metadata=RANGE)
    #: Transverse over axial strain (eq. 35), 0-0.5 for an isotropic solid.
    poisson_ratio: float = field(metadata={"ge": 0.0, "le": 0.5})

    def __validate__(self, path: str) -> None:
        if len(self.young_modulus_mpa) != 2:
            raise ConfigError(
                f"{path}.young_modulus_mpa: must be [E at low force, E at high force], got "
                f"{self.young_modulus_mpa!r}"
            )
        e_lo, e_hi = (float(v) for v in self.young_modulus_mpa)
        if min(e_lo, e_hi) <= 0:
            raise ConfigError(
                f"{path}.young_modulus_mpa: must be > 0, got {self.young_modulus_mpa}"
            )
        if e_hi > e_lo:
            raise ConfigError(
                f"{path}.young_modulus_mpa: E(F) rises with the tension ({e_lo} -> {e_hi} MPa); "
                "the fibre's tensile test has it fall (thesis ch. V 3)"
            )
        if float(self.modulus_force_n[0]) < 0:
            raise ConfigError(f"{path}.modulus_force_n: must be >= 0, got {self.modulus_force_n}")


@dataclass
class FingerConfig:
    """Geometry and limits of the 3-joint finger."""

    link_lengths_mm: LinkLengthsMm
    hard_stops_deg: JointRangesDeg
    operating_deg: JointRangesDeg
    tendon: TendonGeometry
    #: Share of a desired total angle taken by each joint (normalised before use).
    coupling: JointValues
    #: Calibration sweep range of the total (summed) flexion angle.
    total_angle_deg: list[float] = field(metadata=RANGE)
    #: Tendon compliance: elongation per newton of tension (thesis ch. V: about 0.35 mm/N).
    tendon_compliance_mm_per_n: float = field(metadata=positive())
    #: Initial (pre-)tension range drawn per session (thesis ch. V: 1-1.5 N).
    pretension_n: list[float] = field(metadata=RANGE)
    #: Fingertip force range, N (thesis: 3 N the largest measured on the tip).
    tip_force_n: list[float] | None = field(default=None, metadata=RANGE)
    #: Rigid-body model for the dynamics (``rig.dynamics``); ``None`` in configs
    #: written before it existed, which then load but cannot build the dynamics.
    link_masses_g: LinkMassesG | None = None
    #: Each link is a uniform solid cylinder of this radius (its inertia model).
    link_radius_mm: float | None = field(default=None, metadata=positive())
    #: Range of the thesis's base joint theta1 (abduction about the palm normal, thesis Fig. 26).
    abduction_deg: list[float] | None = field(default=None, metadata=RANGE)
    #: Moment arm that turns the tendon force limit into the abduction torque limit.
    abduction_moment_arm_mm: float | None = field(default=None, metadata=positive())
    #: Gravity in the finger's base frame (x along the straight finger, -z towards the palm).
    gravity_m_s2: list[float] | None = None
    #: The fibre's mechanics (section, length, ``E(F)``); the twin's tendons follow it. ``None``
    #: in configs written before it existed.
    fibre: TendonFibre | None = None

    def __validate__(self, path: str) -> None:
        for joint in JOINTS:
            lo, hi = getattr(self.operating_deg, joint)
            stop_lo, stop_hi = getattr(self.hard_stops_deg, joint)
            if lo < stop_lo or hi > stop_hi:
                raise ConfigError(
                    f"{path}.operating_deg.{joint}: [{lo}, {hi}] leaves the hard stops "
                    f"[{stop_lo}, {stop_hi}]"
                )
        weights = self.coupling.as_tuple()
        if min(weights) < 0 or abs(sum(weights) - 1.0) > 1e-6:
            raise ConfigError(
                f"{path}.coupling: shares of the total angle must be >= 0 and sum to 1, got "
                f"{'/'.join(f'{w:g}' for w in weights)} (sum {sum(weights):g})"
            )
        if self.gravity_m_s2 is not None and len(self.gravity_m_s2) != 3:
            raise ConfigError(
                f"{path}.gravity_m_s2: must be an [x, y, z] vector, got {self.gravity_m_s2!r}"
            )


@dataclass
class MotorConfig:
    """The two tendon motors (Dynamixel XL430) and their pulleys."""

    model: str
    ticks_per_rev: int = field(metadata=positive())
    pulley_radius_mm: float = field(metadata=positive())
    flexor_id: int = field(metadata=nonneg())
    extensor_id: int = field(metadata=nonneg())
    #: Allowed tendon travel relative to the rest pose, [min, max] in mm (flexor taken up and
    #: extensor released are both positive when the finger closes).
    safe_travel_mm: list[float] = field(metadata=RANGE)
    max_tendon_force_n: float = field(metadata=positive())
    #: Stall torque, N mm: the present load register counts 0.1 % of it.
    stall_torque_nmm: float = field(metadata=positive())
    #: Profile velocity in Dynamixel units of 0.229 rev/min.
    profile_velocity: int = field(metadata=nonneg())
    #: Motor-state polling rate of the capture loop.
    rate_hz: float = field(metadata=positive())
    #: Modulus of the motors' Realtime Tick (ms); align unwraps it.
    clock_wrap_ms: int = field(metadata=positive())
    #: How far a measured travel may pass ``safe_travel_mm`` (tracking error, back-driving)
    #: before a table is refused (:mod:`pipeline.validation`); ``None``: not checked.
    travel_margin_mm: float | None = field(default=None, metadata=nonneg())


@dataclass
class ColorControls:
    """The colour camera's exposure and white balance, set by hand (auto off) at start.

    The markers' HSV thresholds hold only under the exposure and white balance they were tuned
    at. ``None`` leaves a control as the camera has it (automatic, for exposure and white
    balance). Units are the Kinect's (``k4a_color_control_command_t``); the UVC driver converts.
    """

    #: Exposure time, us (manual exposure).
    exposure_us: int | None = field(default=None, metadata=positive())
    #: White balance colour temperature, K (manual white balance).
    white_balance_k: int | None = field(default=None, metadata={"ge": 1000, "le": 15000})
    #: Sensor gain in the device's own units (Kinect 0-255).
    gain: int | None = field(default=None, metadata=nonneg())
    #: Mains frequency of the room's lights, Hz: the exposure avoids their flicker.
    powerline_hz: int | None = field(default=None, metadata={"choices": (50, 60)})


@dataclass
class CameraConfig:
    """Colour camera (Azure Kinect colour stream) and its pinhole model."""

    width: int = field(metadata=positive())
    height: int = field(metadata=positive())
    fps: float = field(metadata=positive())
    color_format: str
    #: Pinhole intrinsics in pixels.
    fx: float = field(metadata=positive())
    fy: float = field(metadata=positive())
    cx: float = field(metadata=positive())
    cy: float = field(metadata=positive())
    #: Plumb-bob distortion (k1, k2, p1, p2, k3).
    distortion: list[float]
    #: Distance from the camera centre to the finger plane, mm.
    distance_mm: float = field(metadata=positive())
    jpeg_quality: int = field(metadata={"ge": 1, "le": 100})
    #: Constant delay from a frame's exposure to its host receive (before USB jitter), ms; the
    #: align stage subtracts it, the twin adds it.
    exposure_to_host_ms: float = field(metadata={"ge": 0.0, "le": 1000.0})
    #: Modulus of the device timestamps (us); 0 when they never wrap.
    clock_wrap_us: int = field(metadata=nonneg())
    #: Exposure, white balance, gain and powerline set on a real camera at start; ``None``: the
    #: camera's own (automatic) settings.
    controls: ColorControls | None = None
    #: Largest |total - (DIP + PIP + MCP)| of a camera label, deg (:mod:`pipeline.validation`);
    #: ``None``: not checked.
    label_sum_tolerance_deg: float | None = field(default=None, metadata=nonneg())

    def __validate__(self, path: str) -> None:
        exposure_us = self.controls.exposure_us if self.controls is not None else None
        if exposure_us is not None and exposure_us > 1e6 / self.fps:
            raise ConfigError(
                f"{path}.controls.exposure_us: {exposure_us} us is longer than a frame at "
                f"{self.fps} fps ({1e6 / self.fps:.0f} us)"
            )


@dataclass
class BoardConfig:
    """Arduino sensor board: photodiode through a 10-bit ADC, load cells, moving average."""

    rate_hz: float = field(metadata=positive())
    adc_bits: int = field(metadata=positive())
    vref_v: float = field(metadata=positive())
    moving_average_n: int = field(metadata=positive())
    #: Load-cell channels read by the board (x and z at the fingertip stage).
    load_cell_capacity_n: float = field(metadata=positive())
    #: Modulus of the board clock (``micros()``), us.
    clock_wrap_us: int = field(metadata=positive())
    #: Firmware version the host speaks (``FW_VERSION`` of fibercal_board.ino); a board whose
    #: hello reports another one is refused. ``None``: not checked.
    firmware_version: str | None = None
    #: The tendon load cell (HT 5 kg, HX711 channel 2) is fitted: its tension is recorded.
    tendon_load_cell: bool = False


@dataclass
class MarkerSpec:
    """One coloured marker as it appears to the camera."""

    #: Colour in BGR, 0-255 per channel.
    bgr: list[int]
    radius_mm: float = field(metadata=positive())

    def __validate__(self, path: str) -> None:
        if len(self.bgr) != 3 or not all(0 <= int(c) <= 255 for c in self.bgr):
            raise ConfigError(f"{path}.bgr: must be three values in 0-255, got {self.bgr!r}")


@dataclass
class MarkerSet:
    """The five markers, base to tip; each must be present."""

    base: MarkerSpec
    mcp: MarkerSpec
    pip: MarkerSpec
    dip: MarkerSpec
    tip: MarkerSpec


@dataclass
class StageTouchConfig:
    """The stage's axis as a ruler for the fingertip (calibration by touch, ``rig.touch``)."""

    #: Direction the pad advances in the finger's x-z plane, from +x, deg.
    axis_deg: float
    #: The pad's face at stage position 0, in the rig's frame (the finger's nominal base), mm.
    origin_mm: list[float]
    #: Stage positions the touch routine may reach, mm (the lead screw's length).
    travel_mm: list[float] = field(metadata=RANGE)
    #: Radius of the fingertip's silicone pad, mm.
    tip_radius_mm: float = field(metadata=positive())
    #: Detection: a contact is a fingertip load above ``contact_force_n`` (N) on
    #: ``contact_samples`` consecutive rows; the approach stops at ``stop_force_n`` and retracts.
    contact_force_n: float = field(metadata=positive())
    contact_samples: int = field(metadata={"ge": 1})
    stop_force_n: float = field(metadata=positive())
    #: Approach speed near the expected contact, and the margin before it, mm/s and mm.
    approach_speed_mm_s: float = field(metadata=positive())
    approach_margin_mm: float = field(metadata=positive())
    #: Prior sd of a mounting's base offset (mm) and pitch (deg): how far re-mounting moves it.
    mount_offset_sd_mm: float = field(metadata=nonneg())
    mount_pitch_sd_deg: float = field(metadata=nonneg())


@dataclass
class StageConfig:
    """Linear stage that presses a surface into the fingertip (chapter VI)."""

    travel_mm: list[float] = field(metadata=RANGE)
    max_speed_mm_s: float = field(metadata=positive())
    rate_hz: float = field(metadata=positive())
    #: Modulus of the stage controller's clock, ms.
    clock_wrap_ms: int = field(metadata=positive())
    #: Dynamixel ID of the stage's XL430 on the tendon motors' bus (ch. VI 3: three XL430s).
    motor_id: int | None = field(default=None, metadata=nonneg())
    #: Lead-screw advance per turn of the stage XL430, mm.
    lead_screw_pitch_mm: float | None = field(default=None, metadata=positive())
    #: The axis as a ruler for calibration by touch; None: the rig cannot touch-calibrate.
    touch: StageTouchConfig | None = None


@dataclass
class UvcConfig:
    """A UVC webcam through OpenCV's V4L2 backend (``rig.hardware.camera: uvc``)."""

    #: A V4L2 device index (``0``) or a device path (``/dev/video0``, ``/dev/v4l/by-id/...``).
    device: str = "0"
    #: No frame for this long means the camera has stopped: the capture ends, keeping what it
    #: recorded.
    frame_timeout_s: float = field(default=2.0, metadata=positive())
    #: The intrinsics ``make camera-intrinsics`` writes and the camera reports to capture.
    intrinsics_path: str = "data/camera/uvc_intrinsics.json"


@dataclass
class HardwareConfig:
    """Ports and device settings only the real rig needs."""

    motor_port: str
    motor_baudrate: int = field(metadata=positive())
    board_port: str
    board_baudrate: int = field(metadata=positive())
    stage_port: str
    kinect_device_id: int = field(metadata=nonneg())
    #: Seconds without a sensor sample after which motors are stopped.
    stall_timeout_s: float = field(metadata=positive())
    stage_baudrate: int = field(metadata=positive())
    #: Seconds to wait for a stage reply before the stage counts as gone.
    stage_reply_timeout_s: float = field(metadata=positive())
    #: Seconds after opening the board port to wait for its first line (an Uno resets on open).
    board_start_timeout_s: float = field(metadata=positive())
    #: Sign of the raw tick change that takes the flexor up (+1 or -1; depends on the winding).
    flexor_take_up_sign: int = field(metadata={"choices": (-1, 1)})
    #: Sign of the raw tick change that releases the extensor (+1 or -1).
    extensor_release_sign: int = field(metadata={"choices": (-1, 1)})
    #: Extra attempts after a timed-out or corrupt Dynamixel status packet before giving up.
    motor_retries: int = field(metadata=nonneg())
    #: The motor bus adapter's latency, ms: a status packet is awaited twice this plus its
    #: transfer time (dynamixel-sdk's rule, with its ``LATENCY_TIMER`` of 16 ms by default).
    motor_latency_ms: float = field(metadata=positive())
    #: The Robotiq 2F-85 gripper (Modbus RTU): port, baud rate, device id, reply timeout and
    #: how long activation may take.
    gripper_port: str
    gripper_baudrate: int = field(metadata=positive())
    gripper_device_id: int = field(metadata={"ge": 1, "le": 247})
    gripper_timeout_s: float = field(metadata=positive())
    gripper_activate_timeout_s: float = field(metadata=positive())
    #: ``dynamixel``: the stage is the third XL430 on the motor bus (``rig.hardware.dxl_stage``);
    #: ``serial``: a stage controller speaking PROTOCOL.md §2 on ``stage_port``.
    stage_driver: str = field(default="dynamixel", metadata={"choices": ("dynamixel", "serial")})
    #: Sign of the raw tick change that advances the stage into the fingertip (+1 or -1).
    stage_advance_sign: int = field(default=1, metadata={"choices": (-1, 1)})
    #: The colour camera: ``kinect`` (Azure Kinect or Orbbec Femto through pyk4a), ``uvc`` (a
    #: webcam through OpenCV's V4L2 backend, ``rig.hardware.uvc``), ``mkv`` (a recording
    #: replayed) or ``orbbec`` (a Femto through Orbbec's own binding; untested on hardware).
    camera: str = field(default="kinect", metadata={"choices": CAMERA_DRIVERS})
    #: The UVC webcam (``camera: uvc``).
    uvc: UvcConfig | None = None
    #: ``camera: mkv``: the k4arecorder ``.mkv`` replayed in real time as the camera.
    mkv_path: str | None = None
    #: Devices taken from the digital twin instead of hardware (``camera``, ``motors``,
    #: ``stage``): e.g. the board in the AVR emulator with everything else simulated.
    twin_devices: list[str] = field(default_factory=list)

    def __validate__(self, path: str) -> None:
        if self.camera == "mkv" and not self.mkv_path:
            raise ConfigError(f"{path}.mkv_path: set it to the .mkv recording camera=mkv replays")
        for name in self.twin_devices:
            if name not in TWIN_DEVICES:
                raise ConfigError(
                    f"{path}.twin_devices: {name!r} is not one of {list(TWIN_DEVICES)}"
                )


@dataclass
class RigConfig:
    """One rig: the twin (``kind: twin``), the real hardware, or a playback of a recording."""

    name: str
    kind: str = field(metadata={"choices": ("twin", "hardware", "playback")})
    #: Seeds every random draw of a session (numpy takes non-negative seeds only).
    seed: int = field(metadata={"ge": 0})
    finger: FingerConfig
    motor: MotorConfig
    camera: CameraConfig
    board: BoardConfig
    markers: MarkerSet
    stage: StageConfig
    #: Twin parameters (``rig=twin`` only); typed by ``rig.twin.config.TwinConfig``.
    twin: Any = None
    hardware: HardwareConfig | None = None
    #: Recording to play back (``rig=playback`` only).
    playback_path: str | None = None
    #: Soft tactile pad and two-finger gripper (anti-slip grasping, chapters I-II).
    tactile: TactileConfig | None = None
    gripper: GripperConfig | None = None


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _read_group_yaml(group_dir: Path, name: str) -> dict[str, Any]:
    """Read ``group_dir/name.yaml`` applying its Hydra-style ``defaults`` of the same group."""
    import yaml  # lazy: the live loop never needs it, and rig/ imports with numpy alone

    path = group_dir / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"rig={name}: no such config file {path}")
    raw = yaml.safe_load(path.read_text()) or {}
    merged: dict[str, Any] = {}
    own = {k: v for k, v in raw.items() if k != "defaults"}
    self_done = False
    for entry in raw.get("defaults", []):
        if entry == "_self_":
            merged = _deep_merge(merged, own)
            self_done = True
        elif isinstance(entry, str):
            merged = _deep_merge(merged, _read_group_yaml(group_dir, entry))
    return merged if self_done else _deep_merge(merged, own)


def load_rig_config(name: str = "twin", config_dir: Path | str | None = None) -> RigConfig:
    """Read and validate ``configs/rig/<name>.yaml`` without Hydra.

    Parameters
    ----------
    name
        Rig config name (``twin``, ``hardware``, ``playback``).
    config_dir
        The ``configs`` folder; default the repository's.

    Returns
    -------
    RigConfig
        With ``twin`` typed as :class:`rig.twin.config.TwinConfig` when present.
    """
    group = Path(config_dir or CONFIG_DIR) / "rig"
    data = _read_group_yaml(group, name)
    cfg = from_dict(RigConfig, data, "rig")
    if isinstance(cfg.twin, dict):
        from rig.twin.config import TwinConfig

        cfg.twin = from_dict(TwinConfig, cfg.twin, "rig.twin")
    return validate(cfg, "rig")


@functools.cache
def default_rig() -> RigConfig:
    """The twin's rig config from the repository, cached; the default for rig-number lookups."""
    return load_rig_config("twin")


# --------------------------------------------------------------------------------------------
# Anti-slip grasping (chapters I-II): the soft tactile sensor and the two-finger gripper.
# Appended after RigConfig's users; RigConfig reads them through the optional fields below.


@dataclass
class LuGreContactConfig:
    """LuGre friction between the silicone pad and a grasped object (thesis eq. 2, refs 46-48)."""

    #: Bristle (pad shear) stiffness sigma0, N/m.
    sigma0_n_per_m: float = field(metadata=positive())
    #: Bristle damping sigma1, N s/m.
    sigma1_n_s_per_m: float = field(metadata=nonneg())
    #: Viscous friction sigma2, N s/m.
    sigma2_n_s_per_m: float = field(metadata=nonneg())
    #: Static (breakaway) and Coulomb (sliding) friction coefficients.
    mu_static: float = field(metadata=positive())
    mu_coulomb: float = field(metadata=positive())
    #: Stribeck velocity: how fast friction falls from static to Coulomb once sliding, mm/s.
    stribeck_velocity_mm_s: float = field(metadata=positive())

    def __validate__(self, path: str) -> None:
        if self.mu_coulomb > self.mu_static:
            raise ConfigError(
                f"{path}.mu_coulomb: {self.mu_coulomb} is above mu_static {self.mu_static}"
            )


@dataclass
class TactileOpticsConfig:
    """The gap between the pad's two fibre faces (ch. I 2-3, Figs. 2e and 3e)."""

    fibre_diameter_mm: float = field(metadata=positive())
    #: Gap between the faces of the untilted pad, mm.
    initial_gap_mm: float = field(metadata=nonneg())
    #: Transmittance against the gap g(d) = 1 / (1 + (d / gap_scale)^2), mm.
    gap_scale_mm: float = field(metadata=positive())
    #: Gap opened per radian of ridge tilt, mm/rad.
    gap_opening_mm_per_rad: float = field(metadata=nonneg())
    #: Sideways shift of the two faces per radian of tilt, mm/rad.
    face_shift_mm_per_rad: float = field(metadata=nonneg())


@dataclass
class PadMaterialConfig:
    """One silicone the pad can be cast in (ch. I 3: Dragon Skin 10, Mold Star 20T)."""

    #: Fractional intensity drop per newton of normal force (linear over force_linear_n).
    force_slope_per_n: float = field(metadata=positive())
    #: Lateral stiffness of the ridge (tip force per tip deflection), N/mm.
    lateral_stiffness_n_per_mm: float = field(metadata=positive())
    #: Normal stiffness of the ridge (press force per press depth), N/mm.
    normal_stiffness_n_per_mm: float = field(metadata=positive())


@dataclass
class PhaseClassifierConfig:
    """Stick / pre-slip / slip from the intensity slope (see configs/rig/common.yaml)."""

    slope_window_s: float = field(metadata=positive())
    pre_slip_fraction: float = field(metadata={"gt": 0.0, "le": 1.0})
    slip_rise_fraction: float = field(metadata=positive())
    slip_exit_fraction: float = field(metadata={"gt": 0.0, "le": 1.0})
    floor_per_s: float = field(metadata=positive())


@dataclass
class TactileConfig:
    """The soft optical tactile pad: geometry, intensity calibration, bandwidth, noise."""

    #: Height l of the silicone ridge (the thesis's single bristle), eq. 1, mm.
    pad_height_mm: float = field(metadata=positive())
    #: Contact length along the slip direction: an object slipping further is dropped, mm.
    pad_length_mm: float = field(metadata=positive())
    #: Tilt fit f(theta) = p1 theta + p2 of the transmitted intensity, theta in degrees.
    tilt_slope_per_deg: float
    tilt_offset: float = field(metadata=positive())
    #: Range the tilt fit was measured over, deg, and its RMSE.
    tilt_fit_deg: list[float] = field(metadata=RANGE)
    tilt_fit_rmse: float = field(metadata=nonneg())
    #: Tilts beyond this are reported invalid (the fit is extrapolated up to it), deg.
    max_valid_tilt_deg: float = field(metadata=positive())
    #: The gap optics behind the tilt response (ch. I 2-3).
    optics: TactileOpticsConfig
    #: Share of the light loss that creeps (viscoelastic hysteresis) and its time constant, s.
    hysteresis_fraction: float = field(metadata={"ge": 0.0, "le": 1.0})
    hysteresis_tau_s: float = field(metadata=positive())
    #: The pad's silicone, one of ``materials``.
    material: str
    materials: dict[str, PadMaterialConfig]
    #: Force range over which the normal response is linear, N.
    force_linear_n: list[float] = field(metadata=RANGE)
    #: Damping of the ridge's lateral motion, N s/mm.
    lateral_damping_n_s_per_mm: float = field(metadata=positive())
    #: The stick / pre-slip / slip classifier on the intensity stream.
    classifier: PhaseClassifierConfig
    #: The derivative-threshold baseline: slip when ``|dI/dt|`` passes this, 1/s.
    baseline_threshold_per_s: float = field(metadata=positive())
    #: First-order bandwidth of the silicone + fibre response, Hz.
    bandwidth_hz: float = field(metadata=positive())
    #: Sample rate of the board's moving-averaged intensity, Hz.
    rate_hz: float = field(metadata=positive())
    #: White noise on the intensity ratio (1 sigma).
    noise_std: float = field(metadata=nonneg())
    #: At or below this I/I0 the photodiode is dark (no light: LED, fibre or cable).
    dark_ratio: float = field(metadata=positive())
    #: I/I0 of the ADC's full scale: at or above it the photodiode is saturated.
    saturation_ratio: float = field(metadata=positive())
    contact: LuGreContactConfig
    #: The board's analog full scale, V (I0 reads ``full_scale_v / saturation_ratio``).
    full_scale_v: float = field(metadata=positive())

    @property
    def volts_per_ratio(self) -> float:
        """The photodiode voltage of I/I0 = 1 (the untouched pad), V."""
        return self.full_scale_v / self.saturation_ratio

    @property
    def force_slope_per_n(self) -> float:
        """Fractional intensity drop per newton of normal force of the selected material."""
        return self.materials[self.material].force_slope_per_n

    def with_material(self, material: str) -> TactileConfig:
        """The same pad made of ``material`` (a key of ``materials``)."""

        if material not in self.materials:
            raise ConfigError(
                f"rig.tactile.material: {material!r} is not one of {sorted(self.materials)}"
            )
        return dataclasses.replace(self, material=material)

    def __validate__(self, path: str) -> None:
        if self.material not in self.materials:
            raise ConfigError(
                f"{path}.material: {self.material!r} is not one of {sorted(self.materials)}"
            )
        if self.tilt_slope_per_deg >= 0:
            raise ConfigError(
                f"{path}.tilt_slope_per_deg: intensity must fall with tilt, got "
                f"{self.tilt_slope_per_deg}"
            )
        zero_at = -self.tilt_offset / self.tilt_slope_per_deg
        if self.max_valid_tilt_deg >= zero_at:
            raise ConfigError(
                f"{path}.max_valid_tilt_deg: {self.max_valid_tilt_deg} is at or past the tilt "
                f"where the fit reaches zero intensity ({zero_at:.1f} deg)"
            )


@dataclass
class Table3ModelConfig:
    """The thesis's reduced gripper-sensor model (ch. II 4.1, Table 3, eq. 3-5)."""

    #: LuGre contact stiffness sigma0, N/m.
    sigma0_n_per_m: float = field(metadata=positive())
    #: Lumped damping sigma3 = sigma1 + sigma2 (eq. 4), N s/m.
    sigma3_n_s_per_m: float = field(metadata=positive())
    #: Gripper spring k of F_n = k y + alpha (eq. 3), N/m.
    k_n_per_m: float = field(metadata=positive())
    #: Friction coefficient mu of F_c = mu F_n.
    mu: float = field(metadata=positive())


@dataclass
class GripperConfig:
    """Two-finger gripper commanded by jaw distance, the tactile pad on one jaw (thesis: 2F-85)."""

    model: str
    #: Jaw distance the gripper can reach, [closed, open] in mm.
    stroke_mm: list[float] = field(metadata=RANGE)
    #: Jaw speed, mm/s.
    speed_mm_s: float = field(metadata=positive())
    #: Position request counts at the open and the closed end of the stroke.
    position_counts_open_closed: list[int]
    #: Jaw speeds the speed register's 0-255 spans, mm/s.
    speed_range_mm_s: list[float] = field(metadata=RANGE)
    #: Force register setting, 0-255.
    force_count: int = field(metadata={"ge": 0, "le": 255})
    #: Squeeze window of the grasp controllers as the nominal normal force, [min, max] in N.
    force_limits_n: list[float] = field(metadata=RANGE)
    #: Series normal stiffness of the squeeze (both pads and the object), N/mm.
    pad_normal_stiffness_n_per_mm: float = field(metadata=positive())
    #: Rate the controller commands the jaw distance at, Hz.
    control_hz: float = field(metadata=positive())
    #: LuGre contact of the jaw without the sensor (the gripper's own finger pad).
    finger_contact: LuGreContactConfig
    #: The thesis's Table 3 model.
    table3: Table3ModelConfig

    def __validate__(self, path: str) -> None:
        if self.force_limits_n[0] < 0:
            raise ConfigError(f"{path}.force_limits_n: must be >= 0, got {self.force_limits_n}")
        if self.stroke_mm[0] < 0:
            raise ConfigError(f"{path}.stroke_mm: must be >= 0, got {self.stroke_mm}")
