"""Marker extraction speed on 720p JPEG frames, against a naive full-resolution baseline.

On synthetic frames of the finger sweeping 0 -> 120 -> 0 deg (``pipeline/dataset/twin.py``),
one OpenCV thread, decoding included: ``detect_in_jpeg`` with a ``MarkerTracker`` and without,
against a full-resolution decode with one whole-frame ``inRange`` mask per marker. Prints
frames per second, the ratio and each method's joint-angle error against the truth, best of
``--repeats``. See docs/results.md ("Marker detection against a whole-frame baseline").
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from pipeline.config import compose
from pipeline.dataset.twin import render_frame
from pipeline.extract.detection import compile_config, decode_jpeg, hsv_mask
from pipeline.extract.markers import (
    MarkerTracker,
    detect_in_jpeg,
    joint_angles_from_marker_array,
)
from rig.config import default_rig
from rig.kinematics import joint_angles_from_total

ROOT = Path(__file__).resolve().parent.parent


def make_frames(n: int) -> tuple[list[bytes], np.ndarray]:
    """``n`` JPEG frames of a 0 -> 120 -> 0 deg sweep and their true (dip, pip, mcp), (n, 3)."""
    total = 120.0 * np.sin(np.linspace(0.0, np.pi, n))
    angles = np.array([np.ravel(joint_angles_from_total(t)) for t in total])  # (n, 3)
    rng = np.random.default_rng(0)
    jpegs = [render_frame(*a, rng=rng).jpeg for a in angles]
    return jpegs, angles


def baseline_angles(jpeg: bytes, params) -> np.ndarray:
    """Naive: decode full size, threshold the whole frame per colour, centre = mask moments."""
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    centres = np.full((5, 2), np.nan)
    for i, mp in enumerate(params.markers):
        m = cv2.moments(hsv_mask(hsv, mp), binaryImage=True)
        if m["m00"] > 0:
            centres[i] = m["m10"] / m["m00"], m["m01"] / m["m00"]
    return joint_angles_from_marker_array(centres)[:3]


def timed(run: Callable[[], list[np.ndarray]], n: int, repeats: int):
    best, out = np.inf, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run()
        best = min(best, time.perf_counter() - t0)
    return n / best, np.array(out)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    params = compile_config(compose().markers)
    params4 = dataclasses.replace(params, decode_scale=4)
    stops = default_rig().finger.hard_stops_deg
    jpegs, truth = make_frames(args.frames)
    n = len(jpegs)
    kb = np.mean([len(j) for j in jpegs]) / 1024

    def tracked(p) -> Callable[[], list[np.ndarray]]:
        def run() -> list[np.ndarray]:
            tracker = MarkerTracker(p, stops)
            return [np.array(detect_in_jpeg(j, p, tracker).angles_deg[:3]) for j in jpegs]

        return run

    def stateless() -> list[np.ndarray]:
        return [np.array(detect_in_jpeg(j, params).angles_deg[:3]) for j in jpegs]

    def baseline() -> list[np.ndarray]:
        return [baseline_angles(j, params) for j in jpegs]

    def decode_only(scale: int) -> Callable[[], list[np.ndarray]]:
        def run() -> list[np.ndarray]:
            for j in jpegs:
                decode_jpeg(j, scale)
            return [np.full(3, np.nan)] * n

        return run

    print(
        f"{n} synthetic 1280x720 JPEG frames (q90, {kb:.0f} KiB mean), 1 process, 1 OpenCV "
        f"thread, best of {args.repeats}"
    )
    rows = [
        ("baseline", "full decode + whole-frame inRange + mask moments", baseline),
        (
            "tracked",
            f"MarkerTracker, decode 1/{params.decode_scale}, ROI (default)",
            tracked(params),
        ),
        ("stateless", f"no tracker, decode 1/{params.decode_scale}, whole frame", stateless),
        ("tracked4", "MarkerTracker, decode 1/4, ROI", tracked(params4)),
        ("decode", f"floor: decode 1/{params.decode_scale} only", decode_only(params.decode_scale)),
        ("decode1", "baseline's share: full-resolution decode only", decode_only(1)),
    ]
    fps = {}
    for key, label, run in rows:
        fps[key], angles = timed(run, n, args.repeats)
        line = f"  {label:52s} {fps[key]:7.1f} frames/s  {fps[key] / fps['baseline']:5.2f}x"
        if not key.startswith("decode"):
            err = np.abs(angles - truth)
            good = np.isfinite(err).all(axis=1)
            line += (
                f"  angle error median {np.median(err[good]):.3f} deg, "
                f"p95 {np.percentile(err[good], 95):.3f} deg, {n - good.sum()} frames NaN"
            )
        print(line)
    print(
        f"fibercal (default) / baseline: {fps['tracked'] / fps['baseline']:.2f}x "
        f"(target >= 4x); {fps['tracked']:.0f} frames/s per core (target >= 200)"
    )


if __name__ == "__main__":
    main()
