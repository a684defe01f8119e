"""The extract stage's speed on a default twin session, per core, against its previous plumbing.

On ``data/raw/twin-s1.mcap`` (recorded here as ``make all`` records it when missing; the first
line says which), best of ``--repeats``, interleaved: the stage as it ships with
``extract.n_jobs`` 2 and 1, the plumbing it replaced (:func:`previous_extract`: the file read
whole, then again for the frames) and the floor (JPEG decoding alone). Prints frames/s, frames/s
per core (target >= 200) and frames per CPU second. See docs/results.md ("Marker extraction per
core on a default twin session").
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from itertools import islice
from pathlib import Path
from typing import Any

import cv2
import pandas as pd

from pipeline import capture
from pipeline.config import Config, compose, validate_config
from pipeline.extract import cores_used, extract_session, markers_table
from pipeline.extract.detection import compile_config, decode_jpeg
from pipeline.extract.markers import _process_chunk, hard_stops_array
from pipeline.files import dies_with_this_process, markers_path
from pipeline.recording import read_recording

ROOT = Path(__file__).resolve().parent.parent
SESSION = "twin-s1"
#: How make all records its first session (pipeline/run_all/, configs/config.yaml).
CAPTURE = [f"session={SESSION}", "rig.seed=1", "protocol=mixed", "protocol.calibrate=true"]


def previous_extract(cfg: Config, session: str) -> pd.DataFrame:
    """The stage's previous plumbing: read the whole recording, then read it again for the
    frames, chunks of JPEG bytes to the pool (OpenCV threads as they come)."""
    rec = read_recording(ROOT / cfg.paths.raw / f"{session}.mcap")
    params = compile_config(cfg.markers)
    stops = hard_stops_array(cfg.rig.finger.hard_stops_deg)
    rows: list[tuple[int, int, int]] = []

    def jpegs():
        for f in rec.iter_frames():
            rows.append((f.index, f.host_time_ns, f.device_time_us))
            yield f.jpeg

    it = jpegs()
    chunks = iter(lambda: list(islice(it, cfg.extract.chunk_size)), [])
    n_jobs = cfg.extract.n_jobs
    out: list[Any] = []
    if n_jobs <= 1:
        for chunk in chunks:
            out.extend(_process_chunk(chunk, params, stops))
    else:
        with ProcessPoolExecutor(max_workers=n_jobs, **dies_with_this_process()) as pool:
            pending = []
            for chunk in chunks:
                pending.append(pool.submit(_process_chunk, chunk, params, stops))
                while len(pending) >= 2 * n_jobs:
                    out.extend(pending.pop(0).result())
            for fut in pending:
                out.extend(fut.result())
    meta = pd.DataFrame(rows, columns=["index", "host_time_ns", "device_time_us"])
    table = markers_table(meta, out)
    out_path = markers_path(cfg, session)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    table.to_parquet(out_path)
    return table


def cpu_s() -> float:
    """CPU seconds of this process and of its finished (joined) workers so far."""
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def measure(run: Callable[[], Any], repeats: int) -> tuple[float, float, Any]:
    """Best wall s and best CPU s over ``repeats`` runs, and the last result."""
    best_wall = best_cpu = float("inf")
    out = None
    for _ in range(repeats):
        c0, t0 = cpu_s(), time.perf_counter()
        out = run()
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, cpu_s() - c0)
    return best_wall, best_cpu, out


def session_file(work: Path) -> tuple[Path, str]:
    """The recording to use, and where it came from."""
    shipped = ROOT / "data" / "raw" / f"{SESSION}.mcap"
    if shipped.exists():
        return shipped, f"reused {shipped.relative_to(ROOT)}"
    cfg = compose([*CAPTURE, f"paths.raw={work / 'raw'}", "capture.progress=false"])
    capture.run(cfg)
    return work / "raw" / f"{SESSION}.mcap", "recorded here (" + " ".join(CAPTURE) + ")"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="fibercal-bench-extract-"))
    try:
        src, origin = session_file(work)
        raw = work / "raw"
        raw.mkdir(exist_ok=True)
        if src.parent != raw:
            (raw / src.name).symlink_to(src)

        def config(n_jobs: int) -> Config:
            return validate_config(
                compose(
                    [
                        f"session={SESSION}",
                        "overwrite=true",
                        "extract.progress=false",
                        f"extract.n_jobs={n_jobs}",
                        *(f"paths.{k}={work / k}" for k in ("raw", "interim", "processed")),
                    ]
                )
            )

        default_jobs = int(compose().extract.n_jobs)
        cfgs = {n: config(n) for n in sorted({default_jobs, 1})}
        n_frames = extract_session(cfgs[1], SESSION)["frames"]  # also warms the page cache
        print(f"{SESSION}: {n_frames} frames, {src.stat().st_size / 2**20:.0f} MiB, {origin}")
        print(f"  default config: extract.n_jobs {default_jobs}; best of {args.repeats}")
        rows = []
        for n_jobs, cfg in reversed(cfgs.items()):
            tag = "default" if n_jobs == default_jobs else "make all"
            stage = measure(lambda cfg=cfg: extract_session(cfg, SESSION), args.repeats)
            new_table = pd.read_parquet(markers_path(cfg, SESSION))
            prev = measure(lambda cfg=cfg: previous_extract(cfg, SESSION), args.repeats)
            pd.testing.assert_frame_equal(new_table, prev[2])  # the same markers table
            cores = cores_used(n_jobs)
            rows.append((f"stage, {n_jobs} job(s) ({tag})", stage, cores))
            rows.append((f"previous plumbing, {n_jobs} job(s)", prev, cores))
        params = compile_config(cfgs[1].markers)
        jpegs = [f.jpeg for f in read_recording(src).iter_frames()]
        before = cv2.getNumThreads()
        cv2.setNumThreads(1)
        scale = params.decode_scale
        floor = measure(lambda: [decode_jpeg(j, scale) for j in jpegs], args.repeats)
        cv2.setNumThreads(before)
        rows.append((f"floor: decode 1/{scale} only, 1 process", floor, 1))
        fps = {}
        for label, (wall, cpu, _), cores in rows:
            fps[label] = n_frames / wall / cores
            print(
                f"  {label:38s} {n_frames / wall:7.1f} frames/s  {fps[label]:6.1f} frames/s per "
                f"core  {n_frames / cpu:6.1f} frames per CPU s"
            )
        stage_key, prev_key = rows[0][0], rows[1][0]
        print(
            f"stage (default) / previous plumbing: {fps[stage_key] / fps[prev_key]:.2f}x; "
            f"{fps[stage_key]:.0f} frames/s per core (target >= 200); floor "
            f"{fps[rows[-1][0]]:.0f}; markers tables identical"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
