"""The thesis's relations measured on fresh twin sessions, one plot and table row each.

Each ``relation_*`` drives the twin the way the thesis's experiment did (chapter V sweep,
chapter VI presses and loading cycles) and measures the relation from what the devices report
(board counts, load cells, motor travel). See docs/pipeline.md (the twin report).
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from rig.config import JOINTS, RigConfig
from rig.fibre import FibreTendon
from rig.twin import make_twin_rig, run_sweep
from rig.twin.drive import SweepResult
from rig.twin.optics import stretch_transmission

CONTROL_HZ = 50.0


@dataclass
class Row:
    """One line of ``twin_report.md``: the relation, the thesis's figure, the twin's, met?"""

    relation: str
    thesis: str
    twin: str
    ok: bool


def _rig(cfg: RigConfig, seed: int, **stage: float):
    c = copy.deepcopy(cfg)
    c.seed = seed
    for key, value in stage.items():
        setattr(c.stage, key, value)
    rig = make_twin_rig(c)
    for device in (rig.board, rig.stage, rig.motors):  # no camera: the relations need none
        device.start()
    return rig


def _ratio(res: SweepResult) -> np.ndarray:
    """Measured I/I0 per physics step: board counts over their mean in the first second."""
    counts = res.board_counts()
    rest = np.nanmean(counts[: round(len(counts) * 0.05) + 5])
    return counts / rest


def _sweep(cfg: RigConfig, seed: int, cycles: int = 1) -> SweepResult:
    up = np.arange(0.0, 121.0, 5.0)
    totals = np.r_[np.zeros(3), np.tile(np.r_[up, up[::-1][1:]], cycles)]
    return run_sweep(_rig(cfg, seed), totals, 0.5, CONTROL_HZ, start=False)


def _dwell_means(res: SweepResult, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Commanded total and the mean of ``values`` over the settled second half of each dwell."""
    cmd = np.asarray(res.commanded_total_deg)
    edges = np.flatnonzero(np.r_[True, cmd[1:] != cmd[:-1], True])
    out_c, out_v = [], []
    for a, b in itertools.pairwise(edges):
        mid = (a + b) // 2
        out_c.append(cmd[a])
        out_v.append(np.nanmean(values[mid:b]))
    return np.asarray(out_c), np.asarray(out_v)


def relation_bend(cfg: RigConfig, out: Path) -> list[Row]:
    res = _sweep(cfg, cfg.seed, cycles=2)
    ratio = _ratio(res)
    theta = res.steps("theta_total_deg")
    _, r_dw = _dwell_means(res, ratio)
    _, th_dw = _dwell_means(res, theta)
    loss = 1.0 - np.nanmin(r_dw)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(theta, 10 * np.log10(ratio), ".", ms=1, alpha=0.4, label="board samples")
    ax.plot(th_dw, 10 * np.log10(r_dw), "o-", ms=3, label="dwell means")
    ax.set(xlabel="true total angle (deg)", ylabel="L = 10 log10(I/I0) (dB)")
    ax.set_title("Loss vs total angle (thesis Figure 43)")
    ax.legend()
    fig.savefig(out / "loss_vs_total_angle.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    # Friction loop of the same sweep: angle vs flexor travel, loading and unloading.
    flex = res.steps("flexor_mm")
    area = 0.5 * abs(float(np.dot(flex, np.roll(theta, -1)) - np.dot(theta, np.roll(flex, -1))))
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(flex, theta, lw=0.8)
    ax.set(xlabel="flexor travel (mm)", ylabel="true total angle (deg)")
    ax.set_title("Loading / unloading: angle vs tendon travel (sheath friction)")
    fig.savefig(out / "loop_angle_vs_travel.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    tension, stretch = res.steps("flexor_tension_n"), res.steps("flexor_stretch_mm")
    order = np.argsort(tension)
    at_1n = float(np.interp(1.0, tension[order], stretch[order]))
    top = int(np.argmax(tension))
    fibre = FibreTendon(cfg.finger.fibre)
    # Secant modulus the sweep's stretch implies at its largest tension, MPa (N / mm^2).
    e_top = tension[top] * fibre.length_mm / (fibre.area_mm2 * stretch[top])
    e_lo, e_hi = cfg.finger.fibre.young_modulus_mpa
    f_lo, f_hi = cfg.finger.fibre.modulus_force_n
    e_line = e_lo + (e_hi - e_lo) * (min(tension[top], f_hi) - f_lo) / (f_hi - f_lo)
    tmax = max(tension.max(), res.steps("extensor_tension_n").max())
    at_max = int(np.argmax(theta))
    joints = np.array([res.steps(f"theta_{j}_deg")[at_max] for j in JOINTS])
    share = joints / joints.sum()
    w = np.asarray(cfg.finger.coupling.as_tuple())
    w = w / w.sum()
    fmt = "/".join(f"{v:.2f}" for v in share)
    return [
        Row(
            "bend loss over 0-120 deg",
            "10-40 % (Fig. 43, ch. VI 4)",
            f"{loss:.1%}",
            0.10 <= loss <= 0.40,
        ),
        Row(
            "tendon stretch at 1 N",
            "~0.35 mm (ch. V 3)",
            f"{at_1n:.3f} mm",
            abs(at_1n - 0.35) < 0.035,
        ),
        Row(
            f"fibre modulus at the sweep's top tension ({tension[top]:.2f} N)",
            f"E(F) {e_lo:.2f} -> {e_hi:.2f} MPa over {f_lo:g}-{f_hi:g} N: {e_line:.1f} MPa "
            "(ch. V 3)",
            f"{e_top:.1f} MPa",
            abs(e_top - e_line) < 0.01 * e_line,
        ),
        Row(
            "joint shares at 120 deg (DIP/PIP/MCP), this session",
            f"finger.coupling {'/'.join(f'{v:.2f}' for v in w)} (assumed)",
            f"{fmt} (sessions differ: see the mean over four below)",
            True,
        ),
        Row("tendon force in the sweep", "< 5 N (ch. VI 2)", f"max {tmax:.2f} N", tmax < 5.0),
        Row(
            "angle vs tendon travel loop",
            "loading != unloading (ch. V 3, friction)",
            f"area {2 * area / cycles_of(res):.1f} deg mm per cycle",
            area > 1.0,
        ),
    ]


def cycles_of(res: SweepResult) -> int:
    cmd = np.asarray(res.commanded_total_deg)
    return max(1, int(np.sum((cmd[1:] == 120.0) & (cmd[:-1] != 120.0))))


def relation_stretch(cfg: RigConfig, out: Path) -> list[Row]:
    """Figure 52 on its own 30 mm sample, and the same law on the 150 mm tendon."""
    fibre, optics = cfg.finger.fibre, cfg.twin.optics
    nu = fibre.poisson_ratio
    sample_mm = optics.stretch_ref_sample_mm
    # Figure 52's caption: ~28 N stretches the sample ~2 mm at 168.5 MPa.
    sample = FibreTendon(
        dataclasses.replace(fibre, length_mm=sample_mm, young_modulus_mpa=[168.5, 168.5])
    )
    e28 = sample.stretch_mm(28.0)
    loss28 = 1.0 - float(stretch_transmission(e28 / sample_mm, optics, nu))
    loss1 = 1.0 - float(stretch_transmission(1.0 / sample_mm, optics, nu))
    tendon = FibreTendon(fibre)
    forces = np.linspace(0.0, 5.0, 51)
    tendon_loss = [1.0 - float(stretch_transmission(tendon.strain(f), optics, nu)) for f in forces]
    s = np.linspace(0.0, 2.5, 101)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(s, 100 * (1.0 - stretch_transmission(s / sample_mm, optics, nu)),
            label=f"{sample_mm:g} mm sample (Figure 52's)")  # fmt: skip
    ax.plot([tendon.stretch_mm(f) for f in forces], 100 * np.asarray(tendon_loss),
            label=f"{fibre.length_mm:g} mm tendon, 0-5 N")  # fmt: skip
    ax.plot([1.0, 2.0], [15, 30], "kx", label="thesis: <15 % at 1 mm, ~30 % at 2 mm (30 mm)")
    ax.set(xlabel="fibre elongation (mm)", ylabel="stretch loss of light (%)")
    ax.set_title("Loss vs stretch (thesis Figure 52), strain-based (eq. 35)")
    ax.legend(fontsize=8)
    fig.savefig(out / "loss_vs_stretch.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return [
        Row(
            "stretch loss, 28 N on the 30 mm sample",
            "~2 mm, ~30 % (Fig. 52)",
            f"{e28:.2f} mm, {loss28:.1%}",
            abs(e28 - 2.0) < 0.1 and abs(loss28 - 0.30) <= 0.03,
        ),
        Row(
            "stretch loss, 1 mm on the 30 mm sample",
            "< 15 % (ch. VI 2.2)",
            f"{loss1:.1%}",
            loss1 < 0.15,
        ),
        Row(
            f"stretch of the {fibre.length_mm:g} mm tendon at 1 / 3 / 5 N",
            "E(F) 168.52 -> 109.90 MPa (ch. V 3)",
            " / ".join(f"{tendon.stretch_mm(f):.2f}" for f in (1.0, 3.0, 5.0))
            + f" mm; loss at 5 N {tendon_loss[-1]:.1%}",
            tendon_loss[-1] < 0.15,
        ),
    ]


def _press(cfg: RigConfig, seed: int, surface: str, total: float, freq_hz: float):
    speed = 2.0 * (cfg.stage.travel_mm[1] - cfg.stage.travel_mm[0]) * freq_hz
    rig = _rig(cfg, seed, max_speed_mm_s=min(speed, cfg.stage.max_speed_mm_s))
    half = 0.5 / freq_hz
    res = run_sweep(
        rig,
        [total, total, total, total],
        dwell_s=half,
        control_hz=CONTROL_HZ,
        surface=surface,
        stage_mm=[0.0, cfg.stage.travel_mm[1], 0.0, 0.0],
        start=False,
    )
    force = np.hypot([b.force_x_n for b in res.board], [b.force_z_n for b in res.board])
    counts = np.array([b.photodiode_counts for b in res.board], dtype=float)
    rest = counts[: len(counts) // 4].mean()  # first quarter: settled, no contact yet
    return force, counts / rest, res


def relation_force(cfg: RigConfig, out: Path) -> list[Row]:
    rows, slopes = [], {}
    fig, ax = plt.subplots(figsize=(6, 4))
    for surface, colour in (("soft", "tab:blue"), ("hard", "tab:red")):
        for total, marker in ((0.0, "o"), (30.0, "^")):
            force, ratio, _ = _press(cfg, cfg.seed + 1, surface, total, 0.04)
            loaded = force > 0.3
            slope, icpt = np.polyfit(force[loaded], ratio[loaded], 1)
            r2 = 1 - np.var(ratio[loaded] - (slope * force[loaded] + icpt)) / np.var(ratio[loaded])
            slopes[(surface, total)] = (slope, r2)
            ax.plot(
                force[::4],
                ratio[::4],
                marker,
                ms=2,
                color=colour,
                alpha=0.5,
                label=f"{surface}, total {total:.0f} deg: {100 * slope:.1f} %/N, R2 {r2:.2f}",
            )
    ax.set(xlabel="load-cell force, 2-norm (N)", ylabel="I / I0 (before contact)")
    ax.set_title("Force vs intensity by surface (thesis ch. VI, Figures 59-61)")
    ax.legend(fontsize=7)
    fig.savefig(out / "force_vs_intensity.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    r2_min = min(r2 for _, r2 in slopes.values())
    rows.append(
        Row(
            "force-intensity linearity",
            "roughly linear (ch. VI 3.1)",
            f"R2 >= {r2_min:.3f}",
            r2_min > 0.9,
        )
    )
    soft, hard = slopes[("soft", 0.0)][0], slopes[("hard", 0.0)][0]
    rows.append(
        Row(
            "hard vs soft slope",
            "hard clearly steeper (Fig. 59): at least 1.2x",
            f"hard {100 * hard:.2f} %/N, soft {100 * soft:.2f} %/N (ratio {hard / soft:.2f})",
            abs(hard) > 1.2 * abs(soft),
        )
    )
    return rows


def relation_hysteresis(cfg: RigConfig, out: Path) -> list[Row]:
    fig, ax = plt.subplots(figsize=(6, 4))
    areas = {}
    for freq in (0.04, 0.1, 0.2):
        force, ratio, _ = _press(cfg, cfg.seed + 2, "soft", 0.0, freq)
        k = max(1, len(force) // 400)
        f, r = force[::k], ratio[::k]
        areas[freq] = 0.5 * abs(float(np.dot(f, np.roll(r, -1)) - np.dot(r, np.roll(f, -1))))
        ax.plot(f, r, lw=0.8, label=f"{freq} Hz: loop area {areas[freq]:.3f} N")
    ax.set(xlabel="load-cell force (N)", ylabel="I / I0")
    ax.set_title("Loading / unloading at 0.04-0.2 Hz (thesis Figure 63)")
    ax.legend()
    fig.savefig(out / "loop_intensity_vs_force.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    text = ", ".join(f"{f} Hz {a:.3f}" for f, a in areas.items())
    return [
        Row(
            "intensity-force hysteresis",
            "loops at 0.04/0.1/0.2 Hz (Fig. 63)",
            f"areas {text} N",
            min(areas.values()) > 0.002,
        )
    ]


def relation_sessions(cfg: RigConfig, out: Path) -> list[Row]:
    fig, ax = plt.subplots(figsize=(6, 4))
    finals, pre, shares = [], [], []
    for k in range(4):
        res = _sweep(cfg, cfg.seed + 10 + k)
        cmd, theta = _dwell_means(res, res.steps("theta_total_deg"))
        pre.append(res.truth[0]["pretension_n"])
        at_max = int(np.argmax(res.steps("theta_total_deg")))
        j = np.array([res.steps(f"theta_{n}_deg")[at_max] for n in JOINTS])
        shares.append(j / j.sum())
        up = slice(0, int(np.argmax(cmd)) + 1)
        ax.plot(
            cmd[up],
            theta[up] - cmd[up],
            "o-",
            ms=3,
            label=f"seed {cfg.seed + 10 + k}: pre-tension {pre[-1]:.2f} N",
        )
        finals.append(theta[up][-1])
    ax.set(xlabel="commanded total angle (deg)", ylabel="true - commanded (deg)")
    ax.set_title("Session spread of angle vs command (thesis Figure 47)")
    ax.legend(fontsize=8)
    fig.savefig(out / "session_spread.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    spread = float(np.ptp(finals))
    w = np.asarray(cfg.finger.coupling.as_tuple())
    w = w / w.sum()
    mean_share = np.mean(shares, axis=0)
    spread_share = float(np.max(np.std(shares, axis=0, ddof=1)))
    # The mean of four sessions scatters by spread / 2 (its standard error); allow two of them.
    tol = max(0.06, 2.0 * spread_share / np.sqrt(len(shares)))
    return [
        Row(
            "joint shares at 120 deg (DIP/PIP/MCP), mean of 4 sessions",
            f"finger.coupling {'/'.join(f'{v:.2f}' for v in w)} (assumed)",
            "/".join(f"{v:.2f}" for v in mean_share)
            + f" (per session +-{spread_share:.2f}; tolerance {tol:.2f})",
            float(np.max(np.abs(mean_share - w))) < tol,
        ),
        Row(
            "session spread at 120 deg",
            "pre-tension 1-1.5 N differs per session (ch. V 5)",
            f"{spread:.2f} deg; pre-tension {min(pre):.2f}-{max(pre):.2f} N",
            spread > 0.3 and all(1.0 <= p <= 1.5 for p in pre),
        ),
    ]
