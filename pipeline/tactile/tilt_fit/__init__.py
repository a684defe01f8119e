"""``make tactile-tilt-fit``: the tactile pad's tilt fit to a twin sweep (models/tactile_tilt/).

Tilts the twin's pad as the thesis did (ch. II 2.2, Fig. 10; ``configs/tactile/tilt_fit.yaml``,
overridden as ``tactile.tilt_fit.<key>=...``), fits ``f(theta) = p1 theta + p2`` of I/I0 by
least squares and publishes it as ``models/tactile_tilt/v<N>/`` (the newest version is reused
for the same fit). See docs/controllers.md (tactile pad) and docs/artifacts.md.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
from omegaconf import DictConfig

from pipeline.config import CONFIG_DIR, Config, ConfigError, validate_config
from pipeline.publish import next_version, publish_version, record_issued, target_lock
from pipeline.runs import write_json
from pipeline.tactile.settings import TiltProtocol, check_against_pad, read_settings
from rig.config import TactileConfig
from rig.controllers.grasp.tactile_fit import (
    CARD,
    KIND,
    MODEL_JSON,
    SCHEMA_VERSION,
    TactileFit,
    artifact_dir,
    load_tactile_fit,
)
from rig.estimator.artifact import list_versions
from rig.estimator.manifest import sha256_bytes, write_manifest
from rig.grasp_model import deformation_from_tilt_mm
from rig.twin.tactile import TactileSensor

PROTOCOL = Path(CONFIG_DIR) / "tactile" / "tilt_fit.yaml"
#: The thesis's fit (ch. II 2.2), for the report line.
THESIS_FIT = (-0.03871, 1.002, 0.007148)


class TiltFitSummary(TypedDict):
    """The fit (``model.json``'s ``fit`` block) and the version it went to."""

    fit: dict[str, Any]
    version: str
    path: str
    reused: bool


def load_protocol(path: Path | str = PROTOCOL) -> TiltProtocol:
    """Read and check the protocol file without Hydra; errors name the file and key."""
    return read_settings(TiltProtocol, path)


def record_tilt_sweep(
    cfg: TactileConfig, protocol: TiltProtocol, seed: int, dt_s: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """Tilt the twin's pad up and back ``cycles`` times; ``(protractor tilt deg, I/I0)`` points.

    Samples the sensor flags (dark, saturated, NaN) are left out, as the thesis's data would be.
    """
    rng = np.random.default_rng(seed)
    sensor = TactileSensor(cfg, rng)
    lo, hi = protocol.tilt_range_deg
    n = round(protocol.sweep_period_s * protocol.cycles / dt_s)
    tilts, ratios = [], []
    last_t, count = -math.inf, 0
    for i in range(n + 1):
        t = i * dt_s
        phase = (t % protocol.sweep_period_s) / protocol.sweep_period_s
        tilt = lo + (hi - lo) * (1.0 - abs(2.0 * phase - 1.0))
        z = float(deformation_from_tilt_mm(math.radians(tilt), cfg.pad_height_mm))
        sensor.advance(t, dt_s, protocol.normal_force_n, z)
        ts, value = sensor.sample()
        if ts > last_t:
            last_t = ts
            count += 1
            if count % protocol.sample_every == 0 and cfg.dark_ratio < value < cfg.saturation_ratio:
                tilts.append(tilt + protocol.angle_error_deg * float(rng.standard_normal()))
                ratios.append(value)
    return np.array(tilts), np.array(ratios)


def fit_line(tilt_deg: np.ndarray, ratio: np.ndarray, cfg: TactileConfig) -> TactileFit:
    """Least-squares ``f(theta) = p1 theta + p2`` and its RMSE."""
    if tilt_deg.size < 3:
        raise ValueError(f"fit_line: {tilt_deg.size} valid points; a tilt sweep needs more")
    p1, p2 = np.polyfit(tilt_deg, ratio, 1)
    rmse = float(np.sqrt(np.mean((ratio - (p1 * tilt_deg + p2)) ** 2)))
    return TactileFit(
        p1_per_deg=float(p1),
        p2=float(p2),
        rmse=rmse,
        tilt_range_deg=(float(tilt_deg.min()), float(tilt_deg.max())),
        n_points=int(tilt_deg.size),
        material=cfg.material,
    )


def _card(fit: TactileFit, version: str, seed: int) -> str:
    s1, s2, s3 = THESIS_FIT
    return (
        f"# tactile_tilt {version}\n\n"
        f"The tactile pad's tilt line, fitted on a twin tilt sweep (rig seed {seed}, "
        f"{fit.material}): I/I0 = {fit.p1_per_deg:.5f} theta_deg + {fit.p2:.4f}, RMSE "
        f"{fit.rmse:.4f} over {fit.n_points} points, "
        f"{fit.tilt_range_deg[0]:.1f}-{fit.tilt_range_deg[1]:.1f} deg.\n\n"
        f"The thesis's fit (ch. II 2.2): {s1} theta + {s2}, RMSE {s3}.\n\n"
        "Use: `TactileTiltLine(rig_cfg.tactile, load_tactile_fit('models/tactile_tilt'))`. "
        "Valid for tilts inside the range above; beyond it the line is extrapolated.\n"
    )


def export_fit(
    fit: TactileFit, models_dir: Path | str, seed: int, protocol: TiltProtocol
) -> dict[str, Any]:
    """Write ``models/tactile_tilt/v<N>/``; reuse the newest version if it holds the same fit."""
    target_dir = artifact_dir(models_dir)
    target_dir.mkdir(parents=True, exist_ok=True)
    body = {
        "fit": fit.to_json(),
        "protocol": protocol.__dict__ | {"tilt_range_deg": list(protocol.tilt_range_deg)},
        "seed": seed,
    }
    digest = sha256_bytes(repr(sorted(body.items())).encode())
    with target_lock(target_dir):
        versions = list_versions(target_dir)
        if versions:
            newest = versions[-1][1]
            try:
                same = load_tactile_fit(newest) == fit
            except Exception:  # a damaged newest version is not reused
                same = False
            if same:
                return {"version": newest.name, "path": str(newest), "reused": True}
        version = f"v{next_version(target_dir)}"
        meta = {
            "schema_version": SCHEMA_VERSION,
            "kind": KIND,
            "target": "tactile_tilt",
            "version": version,
            "source": {"digest": digest},
            **body,
        }

        def write(tmp: Path) -> None:
            write_json(tmp / MODEL_JSON, meta)
            (tmp / CARD).write_text(_card(fit, version, seed))
            write_manifest(tmp)

        # The rig's own check, before anything is published.
        final = publish_version(target_dir, version, write, load_tactile_fit)
        record_issued(target_dir, {"version": version, "seed": seed})
    return {"version": version, "path": str(final), "reused": False}


def _typed(cfg: DictConfig | Config) -> tuple[Config, TactileConfig]:
    typed = validate_config(cfg)
    tac = typed.rig.tactile
    if tac is None:
        raise ConfigError("rig.tactile: missing from the rig config (configs/rig/common.yaml)")
    assert typed.tactile is not None  # composed from configs/tactile/tilt_fit.yaml
    check_against_pad(typed.tactile, tac)
    return typed, tac


def run(cfg: DictConfig | Config) -> TiltFitSummary:
    """Record, fit, export; return the fit and where it went."""
    typed, tac = _typed(cfg)
    assert typed.tactile is not None
    protocol = typed.tactile.tilt_fit
    tilt, ratio = record_tilt_sweep(tac, protocol, typed.rig.seed)
    fit = fit_line(tilt, ratio, tac)
    out = export_fit(fit, typed.paths.models, typed.rig.seed, protocol)
    return {"fit": fit.to_json(), **out}


def needs_run(cfg: DictConfig | Config) -> bool:
    """Whether ``models/tactile_tilt/`` holds no version yet (a new fit is reused if the same)."""
    typed = validate_config(cfg)
    return not list_versions(artifact_dir(typed.paths.models))


def format_summary(summary: TiltFitSummary) -> str:
    """The fitted line beside the thesis's, and the version written or reused."""
    fit = summary["fit"]
    s1, s2, s3 = THESIS_FIT
    return (
        f"f(theta) = {fit['p1_per_deg']:.5f} theta + {fit['p2']:.4f}, RMSE {fit['rmse']:.4f} "
        f"({fit['n_points']} points; seed: {s1} theta + {s2}, RMSE {s3})\n"
        f"{'reused' if summary['reused'] else 'wrote'} {summary['path']}"
    )
