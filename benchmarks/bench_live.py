"""Benchmark of the live view and of one-message-per-sample recordings, each against a baseline.

1. Capture timing, view on against off (the baseline): a real-time twin capture of a short
   sweep at the default config, a Foxglove-protocol client in another process reading every
   channel; each control tick's lateness read from the recording; runs alternate off, on.
2. Recording format: one minute written with one ``/board/samples`` message per sample against
   schema version 1's batches (the baseline): writer CPU and MB per minute.

Prints; asserts nothing. See docs/live.md. Run: ``python benchmarks/bench_live.py``.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from pipeline import capture  # noqa: E402
from pipeline.config import compose  # noqa: E402
from pipeline.recording import RecordingWriter, read_recording  # noqa: E402
from rig.interfaces import BoardSample, ColorFrame, MotorCommand, MotorState, StageState  # noqa: E402

#: A 15 s sweep: 3 s rest, 0 -> 120 -> 0 deg in 30 deg steps.
SWEEP = [
    "protocol.phases.0.duration_s=3",
    "protocol.phases.1.cycles=1",
    "protocol.phases.1.step_deg=30",
    "protocol.phases.1.dwell_s=0.5",
    "protocol.phases.1.move_s=1.0",
]

CLIENT = r"""
import asyncio, json, struct, sys
import websockets

async def main(port):
    counts, nbytes = {}, 0
    url = f"ws://127.0.0.1:{port}"
    for _ in range(600):  # the capture starts its server after this process
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None)
            break
        except OSError:
            await asyncio.sleep(0.05)
    chans = {}
    while not chans:
        m = json.loads(await ws.recv())
        if m["op"] == "advertise":
            chans = {c["id"]: c["topic"] for c in m["channels"]}
    subs = [{"id": cid, "channelId": cid} for cid in chans]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
    try:
        async for msg in ws:
            if isinstance(msg, bytes) and msg[0] == 1:
                sub = struct.unpack_from("<I", msg, 1)[0]
                counts[chans[sub]] = counts.get(chans[sub], 0) + 1
                nbytes += len(msg)
    except websockets.ConnectionClosed:
        pass
    print(json.dumps({"counts": counts, "bytes": nbytes}))

asyncio.run(main(int(sys.argv[1])))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _lateness_ms(path: str, rate_hz: float) -> np.ndarray:
    """Each tick's lateness: its motor command's host time minus the tick's due time."""
    rec = read_recording(path)
    t0 = int(rec.phases["host_time_ns"].iloc[0])  # tick 0's due time, exactly
    t = rec.motor_command["host_time_ns"].to_numpy(np.int64)
    due = t0 + np.round(np.arange(t.size) * 1e9 / rate_hz).astype(np.int64)
    return (t - due) / 1e6


def capture_once(tmp: Path, k: int, view: bool) -> dict:
    overrides = [f"paths.raw={tmp}", f"session=b{k}", "capture.realtime=true"]
    overrides += ["capture.progress=false", *SWEEP]
    client = None
    if view:
        port = _free_port()
        overrides += ["live.enabled=true", f"live.port={port}", "live.wait_for_client_s=60"]
        client = subprocess.Popen(
            [sys.executable, "-c", CLIENT, str(port)], stdout=subprocess.PIPE, text=True
        )
    cfg = compose(overrides)
    summary = capture.run(cfg)
    late = _lateness_ms(summary["path"], float(cfg.rig.motor.rate_hz))
    out = {
        "late_ticks": summary["late_ticks"],
        "ticks": late.size,
        "p50_ms": float(np.percentile(late, 50)),
        "p99_ms": float(np.percentile(late, 99)),
        "max_ms": float(late.max()),
        "wall_s": summary["wall_s"],
        "duration_s": summary["duration_s"],
    }
    if client is not None:
        got = json.loads(client.communicate(timeout=60)[0])
        out["client_messages"] = sum(got["counts"].values())
        out["client_mb"] = got["bytes"] / 1e6
        out["client_frames"] = got["counts"].get("/camera/color", 0)
        out["annotated"] = got["counts"].get("/live/camera/annotated", 0)
        out["estimates"] = got["counts"].get("/live/estimates", 0)
    return out


def bench_view() -> None:
    print("== capture loop timing, live view on vs off (twin in real time, 50 Hz ticks)")
    runs: dict[bool, list[dict]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for k, view in enumerate((False, True, False, True)):
            runs[view].append(capture_once(Path(tmp), k, view))
    print(f"{'':<10}{'ticks':>7}{'late':>6}{'p50 ms':>9}{'p99 ms':>9}{'max ms':>9}{'wall s':>8}")
    for view in (False, True):
        for r in runs[view]:
            print(
                f"{'view on' if view else 'view off':<10}{r['ticks']:7d}{r['late_ticks']:6d}"
                f"{r['p50_ms']:9.2f}{r['p99_ms']:9.2f}{r['max_ms']:9.2f}{r['wall_s']:8.1f}"
            )
    off, on = runs[False], runs[True]
    for key in ("p99_ms", "max_ms"):
        ratio = np.mean([r[key] for r in on]) / max(np.mean([r[key] for r in off]), 1e-9)
        print(f"  {key[:-3]} lateness, on / off: {ratio:.2f}x")
    late_off, late_on = sum(r["late_ticks"] for r in off), sum(r["late_ticks"] for r in on)
    print(f"  late ticks (> one 20 ms period): {late_on} on vs {late_off} off")
    r = on[-1]
    print(
        f"  the client received {r['client_messages']} messages ({r['client_mb']:.0f} MB: "
        f"{r['client_frames']} frames, {r['annotated']} annotated, {r['estimates']} "
        f"estimates) over {r['duration_s']:.0f} s"
    )


def _jpegs(n: int) -> list[bytes]:
    from benchmarks.bench_recording import make_jpegs

    return make_jpegs(n)


def write_minute(path: Path, layout: str, jpegs: list[bytes] | None) -> float:
    """CPU seconds to write one minute of capture with ``board_layout=layout``."""
    fps, board_hz, motor_hz = 30.0, 200.0, 50.0
    n_ticks = int(60 * motor_hz)
    seq = 0
    t_cpu = time.process_time()
    with RecordingWriter(path, session="bench", board_layout=layout) as w:
        for k in range(n_ticks):
            t = k * 20_000_000
            n = int((k + 1) * board_hz / motor_hz) - int(k * board_hz / motor_hz)
            w.write_board(
                [
                    BoardSample(seq + i, t // 1000 + 5000 * i, t + 5_000_000 * i, 700 + i % 7,
                                0.0123 * i, -0.0456, 1.25 + 0.001 * i)
                    for i in range(n)
                ]
            )  # fmt: skip
            seq += n
            w.write_motor_command(MotorCommand(t, 1000 + k % 500, 900 - k % 500))
            w.write_motor_state(MotorState(k, t, 998 + k % 500, 901 - k % 500, 35, -12))
            w.write_stage(StageState(k, t, 0.0, 0.0, "none"))
            if jpegs is not None and int((k + 1) * fps / motor_hz) > int(k * fps / motor_hz):
                i = int(k * fps / motor_hz)
                w.write_frame(ColorFrame(i, t // 1000, t, "jpeg", jpegs[i % len(jpegs)], 1280, 720))
    return time.process_time() - t_cpu


def bench_format() -> None:
    print("\n== recording format: one /board/samples message per sample vs batches (baseline)")
    jpegs = _jpegs(40)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for frames in (True, False):
            res = {}
            for layout in ("batch", "sample", "batch", "sample"):
                path = d / f"{layout}{frames}.mcap"
                path.unlink(missing_ok=True)
                cpu = write_minute(path, layout, jpegs if frames else None)
                prev = res.get(layout, (np.inf, 0))
                res[layout] = (min(prev[0], cpu), path.stat().st_size / 1e6)
            t0 = time.perf_counter()
            n = len(read_recording(d / f"sample{frames}.mcap").board)
            read_s = time.perf_counter() - t0
            what = "frames + sensors" if frames else "sensors only"
            (cb, mb_b), (cs, mb_s) = res["batch"], res["sample"]
            print(
                f"  {what:<17} writer CPU s/min: batches {cb:6.2f}, per sample {cs:6.2f} "
                f"({cs / cb:.2f}x);  MB/min: {mb_b:7.2f} -> {mb_s:7.2f} ({mb_s / mb_b:.3f}x)"
            )
        print(f"  reading the per-sample minute's tables: {read_s:.2f} s ({n} board samples)")


def main() -> None:
    bench_format()
    print()
    bench_view()


if __name__ == "__main__":
    main()
