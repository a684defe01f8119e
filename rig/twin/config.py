"""Typed parameters of the digital twin (``configs/rig/twin.yaml``, key ``rig.twin``).

Every value lives in the YAML with its source in the thesis (or "assumed: why"); these dataclasses
only give types and bounds (checked by :func:`rig.config.validate`, which names the key). Each
effect has an ``enabled`` switch so tests can isolate it. See docs/twin.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rig.schema import RANGE, ConfigError, PositiveJointValues, nonneg, positive

_FRACTION = {"ge": 0.0, "le": 1.0}
_PROBABILITY = {"ge": 0.0, "le": 1.0}


@dataclass
class SurfaceValues:
    """One value per contact surface on the stage (thesis ch. VI: soft silicone, hard PLA)."""

    soft: float = field(metadata=nonneg())
    hard: float = field(metadata=nonneg())


@dataclass
class SurfaceStiffness(SurfaceValues):
    """A contact stiffness per surface: a surface pushes back, so each must be > 0."""

    soft: float = field(metadata=positive())
    hard: float = field(metadata=positive())


@dataclass
class TwinFinger:
    """Finger statics: torsional joint springs against the two tendons."""

    #: Torsional stiffness of each joint's return spring (flexible-resin hoods), N mm / rad.
    joint_stiffness_nmm_per_rad: PositiveJointValues
    #: Relative spread of the joint stiffness drawn per session (1 sigma).
    stiffness_jitter_frac: float = field(metadata=_FRACTION)
    #: Relative spread of the Table 6 moment-arm geometry drawn per session (1 sigma).
    geometry_jitter_frac: float = field(metadata=_FRACTION)
    #: Newton iterations per physics step (warm-started from the previous step).
    newton_iterations: int = field(metadata={"ge": 1})
    #: Whether the links' weight (``rig.finger.link_masses_g`` under ``rig.finger.gravity_m_s2``,
    #: the masses the chain dynamics use) loads the joints.
    gravity_enabled: bool = True


@dataclass
class TwinFriction:
    """Sheath friction on each tendon: the capstan band, stuck inside it (or a Dahl state)."""

    enabled: bool
    #: Capstan exponent ``mu * wrap`` of each tendon path through the sheaths.
    flexor_mu_wrap: float = field(metadata=nonneg())
    extensor_mu_wrap: float = field(metadata=nonneg())
    #: Relative spread of the friction drawn per session (1 sigma).
    jitter_frac: float = field(metadata=_FRACTION)
    #: Tendon travel over which the friction direction reverses (Dahl slip length), mm;
    #: ``model="dahl"`` only.
    slip_mm: float = field(metadata=positive())
    #: ``stick``: the joint side holds its tension until the motor side leaves the capstan band
    #: (:class:`rig.twin.finger.SheathFriction`); ``dahl``: the ratio follows the travel.
    model: str = field(default="stick", metadata={"choices": ("stick", "dahl")})


@dataclass
class TwinPresentLoad:
    """Present load as the XL430 estimates it from current, in load units (0.1 % of stall)."""

    enabled: bool = True
    #: Gear friction band half-width: constant part and share of the load.
    deadband_units: float = field(default=0.0, metadata=nonneg())
    deadband_load_fraction: float = field(default=0.0, metadata=_FRACTION)
    #: Current-sense zero offset drawn per session and motor (1 sigma).
    offset_units: float = field(default=0.0, metadata=nonneg())
    #: Read noise (1 sigma).
    noise_units: float = field(default=0.0, metadata=nonneg())


@dataclass
class TwinMotors:
    """XL430 position-mode behaviour the config of the motors does not already give."""

    #: Absolute present position at power-up, ticks; the rest pose is the position at start.
    rest_ticks: int = field(metadata=nonneg())
    #: Half-width of the uniform draw added to ``rest_ticks`` per session and motor, ticks.
    rest_jitter_ticks: int = field(metadata=nonneg())
    noise_enabled: bool
    #: Present-position read noise, uniform integer in [-n, n] ticks.
    position_noise_ticks: int = field(metadata=nonneg())
    #: Unit of the profile velocity register, rev/min per unit.
    velocity_unit_rpm: float = field(metadata=positive())
    #: Present load from current (:mod:`rig.twin.present_load`); off: the exact load, rounded.
    present_load: TwinPresentLoad = field(default_factory=lambda: TwinPresentLoad())


@dataclass
class TwinLed:
    """Light source coupling and photodiode front end."""

    #: Photodiode voltage for a fully transmitting fibre at coupling 1, V.
    full_scale_v: float = field(metadata=positive())
    #: LED-to-fibre coupling drawn per session, [min, max].
    coupling: list[float] = field(metadata=RANGE)
    drift_enabled: bool
    #: Random-walk strength of the log coupling, 1 / sqrt(s).
    drift_per_sqrt_s: float = field(metadata=nonneg())
    #: Mean-reversion time of the coupling drift (Ornstein-Uhlenbeck), s.
    drift_tau_s: float = field(metadata=positive())
    noise_enabled: bool
    #: Photodiode amplifier noise at the ADC input (1 sigma), V.
    amplifier_noise_v: float = field(metadata=nonneg())

    def __validate__(self, path: str) -> None:
        if self.coupling[0] <= 0 or self.coupling[1] > 1:
            raise ConfigError(f"{path}.coupling: must lie in (0, 1], got {self.coupling}")


@dataclass
class TwinOptics:
    """Transmission of the fibre: bending, stretching, pinching, viscoelastic lag."""

    enabled: bool
    bend_enabled: bool
    #: Fixed arc length ``l_A`` over which the fibre bends at each joint (eq. 34), mm.
    bend_arc_mm: PositiveJointValues
    #: Bend loss law per joint: ``T = (1 - loss_at_ref) ** ((r_ref / r) ** exponent)``.
    bend_ref_radius_mm: float = field(metadata=positive())
    bend_loss_at_ref: float = field(metadata=_FRACTION)
    bend_exponent: float = field(metadata=positive())
    stretch_enabled: bool
    #: Stretch loss law on the transverse strain ``nu * strain`` (eq. 35), through Figure 52's
    #: point: a sample of ``stretch_ref_sample_mm`` stretched ``stretch_ref_elongation_mm``
    #: loses ``loss_at_ref``; ``loss = loss_at_ref * (strain / strain_ref) ** exponent``.
    stretch_ref_sample_mm: float = field(metadata=positive())
    stretch_ref_elongation_mm: float = field(metadata=positive())
    stretch_loss_at_ref: float = field(metadata=_FRACTION)
    stretch_exponent: float = field(metadata=positive())
    pinch_enabled: bool
    #: Pinch attenuation per newton of tip force, by surface (ch. VI: hard steeper than soft).
    pinch_loss_per_n: SurfaceValues
    #: Relative change of the pinch slope per degree of MCP flexion (posture dependence).
    pinch_posture_gain_per_deg: float
    viscoelastic_enabled: bool
    #: Share of the stretch / pinch state that follows with a lag (standard linear solid).
    viscoelastic_fraction: float = field(metadata=_FRACTION)
    viscoelastic_tau_s: float = field(metadata=positive())
    led: TwinLed
    #: Relative spread (1 sigma) of the bend loss drawn per session (fibre re-seated in its
    #: sheaths at each assembly: where it rubs and how tightly it curves changes).
    bend_jitter_frac: float = field(default=0.0, metadata=_FRACTION)


@dataclass
class TwinContact:
    """The stage's surface pressed into the fingertip pad, and the two load cells."""

    enabled: bool
    #: Contact law ``F = k * depth ** exponent``; ``k`` by surface, N / mm**exponent.
    stiffness_n_per_mm: SurfaceStiffness
    force_exponent: float = field(metadata=positive())
    #: Direction of the contact force on the fingertip in the finger's x-z plane, from +x.
    force_direction_deg: float
    #: Whether the contact force loads the joints through the tip Jacobian.
    torque_enabled: bool
    noise_enabled: bool
    #: Load-cell noise (1 sigma) per axis, N.
    load_cell_noise_n: float = field(metadata=nonneg())
    #: Noise (1 sigma) of the tendon's in-line load cell (``board.tendon_load_cell``), N.
    tendon_load_cell_noise_n: float = field(default=0.0, metadata=nonneg())
    #: With ``torque_enabled``: Newton steps of the finger and the pad solved together, per
    #: physics step (warm-started; stops early once converged).
    press_newton_iterations: int = field(default=20, metadata={"ge": 1})


@dataclass
class TwinCamera:
    """How the twin renders the Kinect's colour frames."""

    #: Image position of the base marker, [u, v] px (keeps the finger in frame over its range).
    base_px: list[float]
    background_bgr: list[int]
    #: Brightness gain of the lighting gradient from the image centre to its corners (< 0 darker).
    vignette_gain: float
    #: Brightness change from the top to the bottom of the image (lamp above the bench).
    vertical_gain: float
    link_bgr: list[int]
    link_width_mm: float = field(metadata=positive())
    noise_enabled: bool
    #: Sensor noise (1 sigma) per channel, grey levels.
    noise_sigma: float = field(metadata=nonneg())
    #: Number of pre-rendered noisy backgrounds cycled at random (rendering speed).
    noise_bank_size: int = field(metadata={"ge": 1})
    blur_probability: float = field(metadata=_PROBABILITY)
    blur_length_px: int = field(metadata={"ge": 1})
    #: Per frame: a marker hidden behind an occluder, or washed out by glare.
    occlusion_probability: float = field(metadata=_PROBABILITY)
    #: Per frame: the camera is bumped so the tip side of the finger leaves the frame.
    exit_probability: float = field(metadata=_PROBABILITY)
    #: Chroma sampling of the MJPG frames: vertical subsampling (4:2:0) moves the centres of
    #: colour markers up or down by up to ~0.15 px depending on where they fall on the 16 px grid.
    chroma_subsampling: str = field(metadata={"choices": ("4:2:2", "4:2:0", "4:4:4")})
    #: Per frame: the frame never reaches the host (USB bandwidth, a busy host); the device
    #: clock and frame index still advance, so the next frame's timestamp shows the gap.
    drop_probability: float = field(default=0.0, metadata=_PROBABILITY)
    #: Per frame: the frame reaches the host late by a delay drawn from ``late_ms``; the frames
    #: after it queue behind it (delivery stays in order), their exposure times unchanged.
    late_probability: float = field(default=0.0, metadata=_PROBABILITY)
    late_ms: list[float] = field(default_factory=lambda: [20.0, 120.0], metadata=RANGE)

    def __validate__(self, path: str) -> None:
        for key in ("background_bgr", "link_bgr"):
            value = getattr(self, key)
            if len(value) != 3 or not all(0 <= int(c) <= 255 for c in value):
                raise ConfigError(f"{path}.{key}: must be three values in 0-255, got {value!r}")
        if len(self.base_px) != 2:
            raise ConfigError(f"{path}.base_px: must be [u, v], got {self.base_px!r}")


@dataclass
class TwinClocks:
    """Each device's own clock (offset, drift) and the USB receive latency."""

    enabled: bool
    #: Magnitude range of the Arduino resonator's drift (sign drawn at random), ppm.
    board_drift_ppm: list[float] = field(metadata=RANGE)
    #: Board ``micros()`` at the start of the session (time since its reset), us.
    board_offset_us: list[float] = field(metadata=RANGE)
    motor_drift_ppm: list[float] = field(metadata=RANGE)
    motor_offset_ms: list[float] = field(metadata=RANGE)
    camera_drift_ppm: list[float] = field(metadata=RANGE)
    #: Kinect device clock at camera start (it restarts there), us.
    camera_offset_us: list[float] = field(metadata=RANGE)
    #: One-sided USB latency: ``min + gamma(shape, mean - min)``, capped at ``max``, ms.
    usb_latency_min_ms: float = field(metadata=nonneg())
    usb_latency_mean_ms: float = field(metadata=nonneg())
    usb_latency_max_ms: float = field(metadata=positive())
    usb_latency_shape: float = field(metadata=positive())
    #: Session time (s after the start) at which the board reboots and ``micros()`` restarts at
    #: 0, as a brown-out or a DTR reset does; ``None``: never. For testing reset detection.
    board_reset_at_s: float | None = field(default=None, metadata=nonneg())

    def __validate__(self, path: str) -> None:
        lo, mean, hi = self.usb_latency_min_ms, self.usb_latency_mean_ms, self.usb_latency_max_ms
        if not lo <= mean <= hi:
            raise ConfigError(f"{path}.usb_latency_mean_ms: must lie in [min, max], got {mean}")


@dataclass
class TwinConfig:
    """Twin parameters; each effect can be switched off for tests."""

    finger: TwinFinger
    friction: TwinFriction
    motors: TwinMotors
    optics: TwinOptics
    contact: TwinContact
    camera: TwinCamera
    clocks: TwinClocks
