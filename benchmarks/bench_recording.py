"""Benchmark of the MCAP recording writer against writing the same JPEG bytes to a raw file.

Named baseline: ``open(path, "wb").write(jpeg_bytes)`` of each frame, nothing else (no board,
no motors, no container). The writer records the same frames plus a 200 Hz board stream
(one message per sample) and 50 Hz motor states, as a capture at 30 fps would. Both run in this
process, on the same disk, in the same run. Prints; no asserts. Takes well under a minute.

Run: ``python benchmarks/bench_recording.py``.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader

from pipeline.recording import RecordingWriter, read_recording
from rig.interfaces import BoardSample, ColorFrame, MotorState

FPS, BOARD_HZ, MOTOR_HZ = 30.0, 200.0, 50.0
N_FRAMES = 300  # 10 s of capture; bytes are scaled to one minute
N_DISTINCT = 40  # more distinct frames than fit in a chunk, so zstd cannot match whole frames


def make_jpegs(n: int, seed: int = 0) -> list[bytes]:
    """Distinct 1280x720 JPEGs of realistic size (gradient + sensor-like noise, quality 90)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:720, 0:1280]
    base = np.dstack([(x / 5) % 256, (y / 3) % 256, ((x + y) / 7) % 256]).astype(np.float32)
    out = []
    for i in range(n):
        img = np.clip(np.roll(base, 7 * i, axis=1) + rng.normal(0, 4, base.shape), 0, 255)
        ok, buf = cv2.imencode(".jpg", img.astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        out.append(buf.tobytes())
    return out


def bench_raw(path: Path, jpegs: list[bytes]) -> float:
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        for i in range(N_FRAMES):
            f.write(jpegs[i % len(jpegs)])
    return time.perf_counter() - t0


def bench_writer(
    path: Path, jpegs: list[bytes] | None, compression: str, n_ticks: int = N_FRAMES
) -> float:
    """Seconds to record ``n_ticks`` capture ticks (frames only if ``jpegs`` is given)."""
    period_ns = int(1e9 / FPS)
    per_tick = BOARD_HZ / FPS
    seq = 0
    t0 = time.perf_counter()
    with RecordingWriter(path, session="bench", compression=compression) as w:
        for i in range(n_ticks):
            t = i * period_ns
            n = int((i + 1) * per_tick) - int(i * per_tick)
            w.write_board(
                [
                    BoardSample(seq + k, (t // 1000) + 5000 * k, t + 5_000_000 * k, 700, 0.12, -0.3)
                    for k in range(n)
                ]
            )
            seq += n
            if jpegs is not None:
                w.write_frame(ColorFrame(i, t // 1000, t, "jpeg", jpegs[i % len(jpegs)], 1280, 720))
            if int((i + 1) * MOTOR_HZ / FPS) > int(i * MOTOR_HZ / FPS):
                w.write_motor_state(MotorState(i, t, 1000 + i, 2000 - i, 12, -7))
    return time.perf_counter() - t0


def ratio(path: Path) -> float:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    comp = sum(c.compressed_size for c in summary.chunk_indexes)
    raw = sum(c.uncompressed_size for c in summary.chunk_indexes)
    return raw / comp


def main() -> None:
    print(f"making {N_DISTINCT} synthetic 1280x720 JPEGs ...")
    jpegs = make_jpegs(N_DISTINCT)
    mean_kb = np.mean([len(j) for j in jpegs]) / 1e3
    print(
        f"mean JPEG size {mean_kb:.0f} kB; {N_FRAMES} frames = {N_FRAMES / FPS:.0f} s at {FPS} fps"
    )
    scale = 60.0 / (N_FRAMES / FPS)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        raw_s = min(bench_raw(d / f"raw{k}.bin", jpegs) for k in range(3))
        raw_us = raw_s / N_FRAMES * 1e6
        print(f"\nbaseline raw open().write(jpeg): {raw_us:8.1f} us/frame")
        print(f"{'writer':<24}{'us/frame':>10}{'x baseline':>12}{'MB/min':>10}{'compr.':>8}")
        for comp in ("zstd", "lz4", "none"):
            times = []
            for k in range(3):
                path = d / f"{comp}{k}.mcap"
                times.append(bench_writer(path, jpegs, comp))
            us = min(times) / N_FRAMES * 1e6
            mb_min = path.stat().st_size * scale / 1e6
            print(
                f"{comp + ' (frames+board+motors)':<24}{us:10.1f}{us / raw_us:12.2f}"
                f"{mb_min:10.1f}{ratio(path):8.2f}"
            )
        raw_mb_min = mean_kb * 1e3 * FPS * 60 / 1e6
        print(f"{'raw JPEG bytes alone':<24}{'':>10}{'':>12}{raw_mb_min:10.1f}")
        # Sensor streams alone: what compression buys on the JSON topics.
        print("\nsensor streams only (200 Hz board + 50 Hz motors), one minute:")
        n_min = int(60 * FPS)
        for comp in ("zstd", "lz4", "none"):
            path = d / f"sensors_{comp}.mcap"
            s = bench_writer(path, None, comp, n_ticks=n_min)
            print(
                f"  {comp:<5} {path.stat().st_size / 1e3:9.1f} kB/min  compression "
                f"{ratio(path):5.2f}  {s / n_min * 1e6:6.1f} us/tick"
            )
        t0 = time.perf_counter()
        r = read_recording(d / "zstd0.mcap")
        n = sum(1 for _ in r.iter_frames())
        read_s = time.perf_counter() - t0
        print(f"\nreader: tables + {n} frames in {read_s:.2f} s ({read_s / n * 1e6:.0f} us/frame)")


if __name__ == "__main__":
    main()
