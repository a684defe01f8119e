"""Benchmark: the share of the board's sample period that fibercal_board.ino's loop uses.

Runs the shipped sketch (``make firmware``) in simavr on an ATmega328P at 16 MHz for 3 s of
emulated time with all three HX711s answering, and sums the cycles the busy pin (D8) is high
in each sample period, against the named baseline, the period itself (``1 / board.rate_hz``);
also one line's UART time at 115200 baud. Counts emulated cycles, so it does not depend on the
host's speed. Prints; no asserts.

Run: ``python benchmarks/bench_firmware.py`` (needs the AVR toolchain: docs/hardware.md).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from rig.config import load_rig_config

ROOT = Path(__file__).resolve().parents[1]

BUILD = ROOT / "build" / "firmware"
F_CPU_HZ = 16_000_000
EMULATED_S = 3.0


def main() -> None:
    if shutil.which("avr-gcc") is None or not Path("/usr/include/simavr/sim_avr.h").exists():
        print("bench_firmware: AVR toolchain or simavr not installed (docs/hardware.md); skipped")
        return
    subprocess.run(["make", "-s", "firmware"], cwd=ROOT, check=True, capture_output=True)
    board = load_rig_config("hardware").board
    period = F_CPU_HZ / board.rate_hz
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "sim.log"
        counts = Path(tmp) / "hx.txt"
        counts.write_text("0 120000 -340000 2500000\n")  # mid-range forces: long printed fields
        subprocess.run(
            [str(BUILD / "board_sim"), str(BUILD / "fibercal_board.elf"), "--log", str(log),
             "--hx711-trace", str(counts), "--duration-s", str(EMULATED_S)],
            check=True, capture_output=True,
        )  # fmt: skip
        starts, busy, line_ends = [], [], []
        for line in log.read_text().splitlines():
            kind, *rest = line.split()
            if kind == "start":
                starts.append(int(rest[0]))
            elif kind == "line":
                line_ends.append(int(rest[0]))
            elif kind == "busy":
                busy.append((int(rest[0]), int(rest[1])))
    s = np.asarray(starts[1:])  # sample lines, after the hello
    b = np.asarray([p for p in busy if p[0] >= s[0]])
    per_period = np.bincount(np.searchsorted(s, b[:, 0], side="right") - 1, weights=b[:, 1])
    share = per_period[:-1] / period
    uart = (np.asarray(line_ends[1:]) - s[: len(line_ends) - 1])[: s.size - 1] / period
    print(f"sample periods measured: {share.size} ({EMULATED_S:g} s emulated, ATmega328P 16 MHz)")
    print(
        f"sample loop busy / sample period ({1e3 / board.rate_hz:g} ms): "
        f"mean {share.mean():.3f}, max {share.max():.3f}"
    )
    print(
        "line on the UART ('$' to '\\n') / sample period: "
        f"mean {uart.mean():.3f}, max {uart.max():.3f}"
    )


if __name__ == "__main__":
    main()
