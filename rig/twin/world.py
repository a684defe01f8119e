"""The twin's one world state, integrated lazily up to the simulated host clock when read.

Physics steps at the board's sample instants; every random stream is spawned from ``rig.seed``
in a fixed order, one per effect. See docs/twin.md, "The world and its clocks".
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections import deque
from typing import Any

import numpy as np

from rig.config import JOINTS, RigConfig
from rig.kinematics import load_units_from_tendon_n, mm_from_ticks
from rig.schema import ConfigError
from rig.touch import Mounting, contact_position_mm
from rig.twin.board import MovingAverage
from rig.twin.clocks import DeviceClock, TwinClock, UsbLatency, draw_drift_ppm, draw_offset
from rig.twin.config import TwinConfig
from rig.twin.contact import (
    PressedTip,
    StageAxis,
    contact_force_n,
    force_components_n,
    solve_pressed_tip,
)
from rig.twin.finger import FingerState, FingerStatics, SheathFriction
from rig.twin.motors import MotorAxis
from rig.twin.optics import Optics, photodiode_counts
from rig.twin.present_load import PresentLoad, PresentLoadParams

_STREAMS = (
    "session", "clocks", "motors", "optics", "board", "loadcell", "camera",
    "usb_board", "usb_motors", "usb_camera", "load", "tendon_cell", "camera_faults", "mount",
)  # fmt: skip


def _perturbed_finger(cfg: RigConfig, frac: float, rng: np.random.Generator) -> Any:
    """The session's finger: Table 6 moment-arm geometry scaled by ``1 + N(0, frac)``."""
    finger = copy.deepcopy(cfg.finger)
    for group in ("a_mm", "b_mm", "r_mm"):
        node = getattr(finger.tendon, group)
        for joint in JOINTS:
            setattr(node, joint, getattr(node, joint) * (1.0 + frac * rng.standard_normal()))
    return finger


class World:
    """Physics, noise and clocks of one twin session.

    Parameters
    ----------
    cfg
        Validated rig config with ``cfg.twin`` a :class:`~rig.twin.config.TwinConfig`.
    clock
        The simulated host clock all devices share.
    """

    def __init__(self, cfg: RigConfig, clock: TwinClock) -> None:
        if not isinstance(cfg.twin, TwinConfig):
            raise TypeError("rig.twin: the twin needs the `twin:` block of configs/rig/twin.yaml")
        if cfg.finger.fibre is None:
            raise ConfigError("rig.finger.fibre: missing, the twin's tendons need it")
        self.cfg = cfg
        self.twin: TwinConfig = cfg.twin
        self.clock = clock
        seqs = np.random.SeedSequence(int(cfg.seed)).spawn(len(_STREAMS))
        self.rng = {name: np.random.default_rng(s) for name, s in zip(_STREAMS, seqs, strict=True)}
        s, rs = self.twin, self.rng["session"]

        # Session draws: pre-tension, spring stiffness, geometry, friction.
        self.pretension_n = float(rs.uniform(*cfg.finger.pretension_n))
        k = np.asarray(s.finger.joint_stiffness_nmm_per_rad.as_tuple())
        self.stiffness = k * (1.0 + s.finger.stiffness_jitter_frac * rs.standard_normal(3))
        self.stiffness = np.maximum(self.stiffness, 0.1 * k)
        self.finger = _perturbed_finger(cfg, s.finger.geometry_jitter_frac, rs)
        mu = [
            max(0.0, m * (1.0 + s.friction.jitter_frac * rs.standard_normal()))
            for m in (s.friction.flexor_mu_wrap, s.friction.extensor_mu_wrap)
        ]
        self.statics = FingerStatics(
            self.finger, self.stiffness, self.pretension_n, s.finger.newton_iterations,
            gravity=s.finger.gravity_enabled,
        )  # fmt: skip
        self.friction = SheathFriction(s.friction, mu[0], mu[1], self.statics.fibre)
        # Drawn last, so the earlier session draws are unchanged whatever this spread is.
        bend_scale = max(0.1, 1.0 + s.optics.bend_jitter_frac * rs.standard_normal())
        fibre = cfg.finger.fibre
        self.optics = Optics(s.optics, self.rng["optics"], bend_scale, fibre.poisson_ratio)
        self._fibre_length_mm = 2.0 * fibre.length_mm  # flexor and extensor: one fibre

        # Clocks: the board's resonator sets the physics step.
        rc, on = self.rng["clocks"], s.clocks.enabled
        self.t0_ns = clock.now_ns()
        self.board_clock = DeviceClock(
            draw_offset(s.clocks.board_offset_us, rc, on),
            draw_drift_ppm(s.clocks.board_drift_ppm, rc, on),
            1e6,
            self.t0_ns,
            wrap=cfg.board.clock_wrap_us,
        )
        self.motor_clock = DeviceClock(
            draw_offset(s.clocks.motor_offset_ms, rc, on),
            draw_drift_ppm(s.clocks.motor_drift_ppm, rc, on),
            1e3,
            self.t0_ns,
            wrap=cfg.motor.clock_wrap_ms,
        )
        # The stage controller's clock: the motors' oscillator draws (no extra random draw, so
        # seeds keep their numbers), its own counter width.
        self.stage_clock = DeviceClock(
            self.motor_clock.offset, self.motor_clock.drift_ppm, 1e3, self.t0_ns,
            wrap=cfg.stage.clock_wrap_ms,
        )  # fmt: skip
        reset_s = s.clocks.board_reset_at_s if on else None
        self._board_reset_ns = None if reset_s is None else self.t0_ns + round(reset_s * 1e9)
        self.camera_drift_ppm = draw_drift_ppm(s.clocks.camera_drift_ppm, rc, on)
        self.camera_offset_us = draw_offset(s.clocks.camera_offset_us, rc, on)
        # One stream per device: how often capture polls one never changes another's timing.
        self.board_latency = UsbLatency(s.clocks, self.rng["usb_board"])
        self.motor_latency = UsbLatency(s.clocks, self.rng["usb_motors"])
        self.camera_latency = UsbLatency(s.clocks, self.rng["usb_camera"])
        self.period_ns = 1e9 / cfg.board.rate_hz / self.board_clock.rate
        self.dt_s = self.period_ns * 1e-9

        # Motors and stage.
        rm, m = self.rng["motors"], s.motors
        speed_rev_s = cfg.motor.profile_velocity * m.velocity_unit_rpm / 60.0
        speed = speed_rev_s * cfg.motor.ticks_per_rev
        rest = [m.rest_ticks + int(rm.integers(-m.rest_jitter_ticks, m.rest_jitter_ticks + 1))]
        rest.append(m.rest_ticks + int(rm.integers(-m.rest_jitter_ticks, m.rest_jitter_ticks + 1)))
        self.flexor = MotorAxis(rest[0], speed)
        self.extensor = MotorAxis(rest[1], speed)
        self.stage = StageAxis(cfg.stage.travel_mm, cfg.stage.max_speed_mm_s)
        # The mounting (where the base sits against the stage's rig frame), on its own stream
        # so every other draw of a seed is unchanged; it matters only to a touch.
        self.touch = cfg.stage.touch
        self.mounting = Mounting()
        if self.touch is not None:
            rm = self.rng["mount"]
            off = self.touch.mount_offset_sd_mm * rm.standard_normal(2)
            pitch = self.touch.mount_pitch_sd_deg * float(rm.standard_normal())
            self.mounting = Mounting(float(off[0]), float(off[1]), pitch)
            # The pad pushes along the axis, in the finger's base frame (pitched).
            self._touch_contact = dataclasses.replace(
                s.contact, force_direction_deg=self.touch.axis_deg + pitch
            )

        self._mm_per_tick = float(mm_from_ticks(1, cfg.motor))
        # Present load from current; the per-session current-sense zero is drawn on its own stream.
        pl, rl = m.present_load, self.rng["load"]
        params = PresentLoadParams(
            pl.enabled, pl.deadband_units, pl.deadband_load_fraction, pl.offset_units,
            pl.noise_units,
        )  # fmt: skip
        self.flexor_load = PresentLoad(params, pl.offset_units * float(rl.standard_normal()))
        self.extensor_load = PresentLoad(params, pl.offset_units * float(rl.standard_normal()))
        # State.
        self.k_step = 0
        self.t_ns = self.t0_ns
        self.state: FingerState = self.statics.solve(0.0, 0.0, np.zeros(3))
        self._theta_prev = self.state.theta_rad.copy()
        self._solve_key: tuple[Any, ...] | None = None
        # contact.torque_enabled: the unloaded statics (where the tip first meets the surface)
        # and the last press solution (the next step's warm start).
        self._free: FingerState = self.state
        self._free_key: tuple[float, ...] | None = None
        self._press: PressedTip | None = None
        self._x_prev = (0.0, 0.0)
        self._moving_avg = MovingAverage(cfg.board.moving_average_n)
        self.board_pending: deque[tuple[int, int, int, float, float, float | None]] = deque()
        self.truth_records: list[dict[str, Any]] = [self.session_record()]
        self._transmission_rest: float | None = None
        #: The camera, once started: ``next_exposure_ns`` and ``on_exposure(t_ns, theta_rad)``.
        self.camera_hook: Any = None

    # ----------------------------------------------------------------------------------------
    def session_record(self) -> dict[str, Any]:
        """What the session drew, for the ground truth (``source = "session"``)."""
        return {
            "source": "session",
            "t_ns": self.t0_ns,
            "seed": int(self.cfg.seed),
            "pretension_n": self.pretension_n,
            "joint_stiffness_nmm_per_rad": [float(v) for v in self.stiffness],
            "friction_mu_wrap": [float(v) for v in self.friction.mu],
            "led_coupling_base": self.optics.led.base,
            "bend_loss_at_ref": self.optics.bend_loss_at_ref,
            "flexor_rest_ticks": self.flexor.rest_ticks,
            "extensor_rest_ticks": self.extensor.rest_ticks,
            "mount_offset_mm": [self.mounting.offset_x_mm, self.mounting.offset_z_mm],
            "mount_pitch_deg": self.mounting.pitch_deg,
            "board_clock": self.board_clock.mapping(),
            "motor_clock": self.motor_clock.mapping(),
            "camera_drift_ppm": self.camera_drift_ppm,
            "camera_offset_us": self.camera_offset_us,
        }

    def motor_read_noise(self) -> tuple[int, int]:
        """Present-position read noise of both motors, whole ticks."""
        m = self.twin.motors
        if not m.noise_enabled or m.position_noise_ticks == 0:
            return 0, 0
        n = self.rng["motors"].integers(-m.position_noise_ticks, m.position_noise_ticks + 1, 2)
        return int(n[0]), int(n[1])

    def advance_to_now(self) -> None:
        self.advance_to(self.clock.now_ns())

    def advance_to(self, t_ns: int) -> None:
        """Integrate every step whose instant is at or before ``t_ns``."""
        while self.t0_ns + (self.k_step + 1) * self.period_ns <= t_ns:
            self._step()

    # ----------------------------------------------------------------------------------------
    def _step(self) -> None:
        s, cfg = self.twin, self.cfg
        self.k_step += 1
        dt = self.dt_s
        t_ns = self.t0_ns + round(self.k_step * self.period_ns)
        f_before, e_before = self.flexor.position_ticks, self.extensor.position_ticks
        self.flexor.step(dt)
        self.extensor.step(dt)
        self.stage.step(dt)
        xf = (self.flexor.present_ticks - self.flexor.rest_ticks) * self._mm_per_tick
        xe = (self.extensor.present_ticks - self.extensor.rest_ticks) * self._mm_per_tick
        gf, ge = self.friction.update(xf - self._x_prev[0], xe - self._x_prev[1], self.state)
        self._x_prev = (xf, xe)
        self._theta_prev = self.state.theta_rad
        touch_mm = None
        if self.stage.frame == "touch":
            depth, force, touch_mm = self._solve_touch(xf, xe, gf, ge)
        elif s.contact.torque_enabled:
            depth, force = self._solve_press(xf, xe, gf, ge)
        else:
            depth = max(self.stage.position_mm, 0.0) if self.stage.surface != "none" else 0.0
            force = contact_force_n(depth, self.stage.surface, s.contact)
            # Quasi-static: with unchanged inputs the equilibrium is unchanged (dwell phases).
            key = (xf, xe, gf, ge, 0.0, 0.0)
            if key != self._solve_key:
                self.state = self.statics.solve(xf, xe, self.state.theta_rad, gf, ge)
                self._solve_key = key
        fx, fz = force_components_n(
            force, self._touch_contact if self.stage.frame == "touch" else s.contact
        )
        st = self.state
        # Winding in (flexor forward, extensor backward) drives the gears' friction too.
        motor = cfg.motor
        self.flexor_load.update(
            float(load_units_from_tendon_n(st.flexor_n, motor)),
            int(np.sign(self.flexor.position_ticks - f_before)),
        )
        self.extensor_load.update(
            float(load_units_from_tendon_n(st.extensor_n, motor)),
            -int(np.sign(self.extensor.position_ticks - e_before)),
        )
        stretch = st.flexor_stretch_mm + st.extensor_stretch_mm
        # The fibre's mean strain: both tendons are one fibre the light runs through.
        strain = stretch / self._fibre_length_mm
        opt = self.optics.step(dt, st.theta_rad, strain, force, self.stage.surface)

        if self._transmission_rest is None:
            self._transmission_rest = opt["transmission"]
        led = s.optics.led
        volts_true = led.full_scale_v * opt["transmission"]
        noise = 0.0
        if led.noise_enabled and led.amplifier_noise_v > 0:
            noise = led.amplifier_noise_v * float(self.rng["board"].standard_normal())
        adc = photodiode_counts(volts_true + noise, cfg.board.adc_bits, cfg.board.vref_v)
        counts = self._moving_avg.push(int(adc))
        fx_m, fz_m = fx, fz
        c = s.contact
        if c.noise_enabled and c.load_cell_noise_n > 0:
            n = self.rng["loadcell"].standard_normal(2) * c.load_cell_noise_n
            fx_m, fz_m = fx + float(n[0]), fz + float(n[1])
        if self._board_reset_ns is not None and t_ns >= self._board_reset_ns:
            self._reset_board_clock(t_ns)
        dev_us = self.board_clock.read(t_ns)
        host_ns = self.board_latency.receive_ns(t_ns)
        tendon_n = None
        if cfg.board.tendon_load_cell:
            # In line with the flexor between pulley and finger: the motor-side tension.
            tendon_n = st.flexor_n
            if c.noise_enabled and c.tendon_load_cell_noise_n > 0:
                tendon_n += c.tendon_load_cell_noise_n * float(
                    self.rng["tendon_cell"].standard_normal()
                )
            tendon_n = round(tendon_n, 4)
        self.board_pending.append(
            (dev_us, host_ns, counts, round(fx_m, 4), round(fz_m, 4), tendon_n)
        )

        th_deg = np.degrees(st.theta_rad)
        self.truth_records.append(
            {
                "source": "step",
                "t_ns": t_ns,
                "theta_dip_deg": float(th_deg[0]),
                "theta_pip_deg": float(th_deg[1]),
                "theta_mcp_deg": float(th_deg[2]),
                "theta_total_deg": float(th_deg.sum()),
                "flexor_mm": xf,
                "extensor_mm": xe,
                "flexor_tension_n": st.flexor_n,
                "extensor_tension_n": st.extensor_n,
                "flexor_joint_tension_n": st.flexor_joint_n,
                "extensor_joint_tension_n": st.extensor_joint_n,
                "flexor_stretch_mm": st.flexor_stretch_mm,
                "extensor_stretch_mm": st.extensor_stretch_mm,
                "stretch_mm": stretch,
                "strain": strain,
                "force_n": math.hypot(fx, fz),
                "force_x_n": fx,
                "force_z_n": fz,
                "contact_depth_mm": depth,
                "stage_mm": self.stage.position_mm,
                "stage_frame": self.stage.frame,
                # Where the pad would first touch the unloaded tip (touch frame only), mm.
                "touch_contact_mm": touch_mm,
                "surface": self.stage.surface,
                **opt,
                "intensity_ratio_true": opt["transmission"] / self._transmission_rest,
                "photodiode_v": volts_true,
                "board_device_time_us": dev_us,
                "board_host_time_ns": host_ns,
            }
        )
        self._snapshot_exposures(t_ns)

    def _solve_press(self, xf: float, xe: float, gf: float, ge: float) -> tuple[float, float]:
        """The finger yielding to the stage (``contact.torque_enabled``): sets ``self.state``.

        The unloaded statics at the same tendon travels fix where the tip first meets the
        surface; the press solve makes the pad law and the loaded statics agree. Returns the
        pad's compression (mm) and force (N).
        """
        key = (xf, xe, gf, ge)
        if key != self._free_key:
            self._free = self.statics.solve(xf, xe, self._free.theta_rad, gf, ge)
            self._free_key = key
        press_key = (*key, self.stage.position_mm, self.stage.surface)
        if press_key != self._solve_key:
            self._press = solve_pressed_tip(
                self.statics, self._free, xf, xe, (gf, ge), self.stage.position_mm,
                self.stage.surface, self.twin.contact, self._press,
            )  # fmt: skip
            self.state = self._press.state
            self._solve_key = press_key
        assert self._press is not None
        return self._press.compression_mm, self._press.force_n

    def _solve_touch(
        self, xf: float, xe: float, gf: float, ge: float
    ) -> tuple[float, float, float]:
        """The stage as a ruler (``stage.touch``): its position is absolute along the axis, so
        the pad's travel beyond first contact is the position less where the unloaded tip
        meets it (:func:`rig.touch.contact_position_mm`, the session's mounting); the finger
        always yields to the touch (the contact torque on). Returns compression (mm), force
        (N) and the contact position (mm)."""
        assert self.touch is not None
        key = (xf, xe, gf, ge)
        if self._press is None or self._press.force_n <= 0.0:
            # Unloaded, the free finger is the finger: track it from the current state (the
            # free statics last solved may be from before the touch frame, far from here).
            self._free, self._free_key = self.state, None
        if key != self._free_key:
            self._free = self.statics.solve(xf, xe, self._free.theta_rad, gf, ge)
            self._free_key = key
        contact = float(
            contact_position_mm(
                np.degrees(self._free.theta_rad), self.cfg.finger, self.touch, self.mounting
            )
        )
        travel = self.stage.position_mm - contact
        press_key = (*key, self.stage.position_mm, "touch")
        if press_key != self._solve_key:
            self._press = solve_pressed_tip(
                self.statics, self._free, xf, xe, (gf, ge), travel, "hard",
                self._touch_contact, self._press,
            )  # fmt: skip
            self.state = self._press.state
            self._solve_key = press_key
        assert self._press is not None
        return self._press.compression_mm, self._press.force_n, contact

    def _reset_board_clock(self, t_ns: int) -> None:
        """The board reboots: ``micros()`` restarts at 0 on the same resonator."""
        c = self.board_clock
        self.board_clock = DeviceClock(0.0, c.drift_ppm, c.units_per_s, t_ns, wrap=c.wrap)
        self._board_reset_ns = None
        self.truth_records.append(
            {"source": "board_reset", "t_ns": t_ns, "board_clock": self.board_clock.mapping()}
        )

    def _snapshot_exposures(self, t_ns: int) -> None:
        """Joint angles at each camera exposure up to ``t_ns`` (linear between steps)."""
        t_prev = t_ns - self.period_ns
        hook = self.camera_hook
        while hook is not None and hook.next_exposure_ns <= t_ns:
            t_exp = hook.next_exposure_ns
            a = min(max((t_exp - t_prev) / self.period_ns, 0.0), 1.0)
            hook.on_exposure(
                t_exp, self._theta_prev + a * (self.state.theta_rad - self._theta_prev)
            )

    def take_truth(self) -> list[dict[str, Any]]:
        """Truth records since the last call (the first call includes the session record)."""
        self.advance_to_now()
        out, self.truth_records = self.truth_records, []
        return out
