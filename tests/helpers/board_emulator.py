"""Test helper: the board firmware running in simavr (``rig/firmware/sim/board_sim.c``).

:func:`build_firmware` runs ``make firmware`` once (arduino-mk + gcc against libsimavr);
:class:`BoardEmulator` starts the harness on that ELF with a photodiode voltage trace and HX711
count traces, and exposes the pseudo-terminal its UART is bridged to (``port``) and the events
it logged (:meth:`BoardEmulator.events`, after it exited). :func:`twin_voltage_trace` takes the
photodiode volts from the twin's optics over a sweep, so ADC0 sees what the twin's finger sends.
"""

from __future__ import annotations

import dataclasses
import fcntl
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
BUILD = REPO / "build" / "firmware"
ELF = BUILD / "fibercal_board.elf"
HEX = BUILD / "fibercal_board.hex"
HARNESS = BUILD / "board_sim"
F_CPU_HZ = 16_000_000
#: What `make firmware` needs (Debian: gcc-avr avr-libc arduino-mk arduino-core-avr simavr
#: libsimavr-dev); the firmware tests skip, naming what is missing, only when one is absent.
TOOLCHAIN = {
    "avr-gcc (gcc-avr)": lambda: shutil.which("avr-gcc") is not None,
    "avr-libc": lambda: Path("/usr/lib/avr/include/avr/io.h").exists(),
    "arduino-mk": lambda: Path("/usr/share/arduino/Arduino.mk").exists(),
    "arduino-core-avr": lambda: Path("/usr/share/arduino/hardware/arduino/avr/cores").exists(),
    "libsimavr-dev": lambda: Path("/usr/include/simavr/sim_avr.h").exists(),
    "gcc": lambda: shutil.which("gcc") is not None,
}


def missing_toolchain() -> list[str]:
    """Names of the toolchain parts that are not installed."""
    return [name for name, present in TOOLCHAIN.items() if not present()]


def build_firmware() -> None:
    """``make firmware``: the sketch's ELF + HEX and the harness, into ``build/firmware``.

    Once per test session and process; make rebuilds only what changed, so a later session
    reuses the build. Parallel test workers share ``build/firmware``: an exclusive lock on a
    file there serialises their builds, so one compiles and the others find it up to date.
    """
    BUILD.mkdir(parents=True, exist_ok=True)
    with open(BUILD / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.run(
            ["make", "-s", "firmware"], cwd=REPO, capture_output=True, text=True, check=False
        )
    if proc.returncode != 0:
        raise RuntimeError(f"make firmware failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")


def twin_voltage_trace(seed: int = 0, duration_s: float = 2.0) -> np.ndarray:
    """``(t_s, volts)`` rows: the twin's photodiode volts (noise-free) over a 0-120-0 deg sweep.

    One row per twin step (the board's 200 Hz), time from the first step.
    """
    from rig.config import load_rig_config
    from rig.twin import make_twin_rig, run_sweep

    rig = make_twin_rig(dataclasses.replace(load_rig_config("twin"), seed=seed))
    n = 8
    totals = np.concatenate([np.linspace(0, 120, n), np.linspace(120, 0, n)])
    result = run_sweep(rig, totals, dwell_s=duration_s / (2 * n), control_hz=50.0)
    t_ns = result.steps("t_ns").astype(np.float64)
    volts = result.steps("photodiode_v")
    return np.column_stack([(t_ns - t_ns[0]) / 1e9, volts])


def write_trace(path: Path, rows: np.ndarray, fmt: str) -> Path:
    """Write trace rows ``t_s v...`` one per line, as the harness reads them."""
    with open(path, "w") as f:
        for row in rows:
            f.write(fmt.format(*row) + "\n")
    return path


@dataclass
class Events:
    """What the harness logged: cycle counts (16 MHz) of each event."""

    line_cycles: list[int] = field(default_factory=list)
    start_cycles: list[int] = field(default_factory=list)
    busy: list[tuple[int, int]] = field(default_factory=list)
    resets: list[tuple[int, str]] = field(default_factory=list)
    hx_reads: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    adc: list[tuple[int, int]] = field(default_factory=list)
    summary: dict[str, str] = field(default_factory=dict)


class BoardEmulator:
    """The harness as a context manager; ``port`` is the pty the host driver opens."""

    def __init__(
        self,
        workdir: Path,
        *,
        adc_trace: Path | None = None,
        adc_pipe: str | None = None,
        hx711_trace: Path | None = None,
        duration_s: float | None = None,
        realtime: bool = False,
        dtr_reset: bool = True,
        reset_at_s: float | None = None,
        noise_at_s: float | None = None,
        tendon: bool = True,
    ) -> None:
        self.log_path = workdir / "board_sim.log"
        args = [str(HARNESS), str(ELF), "--log", str(self.log_path)]
        if adc_trace is not None:
            args += ["--adc-trace", str(adc_trace)]
        #: Trace lines written to the harness's stdin (``--adc-trace -``), as a pipe would.
        self.adc_pipe = adc_pipe
        if adc_pipe is not None:
            args += ["--adc-trace", "-"]
        if hx711_trace is not None:
            args += ["--hx711-trace", str(hx711_trace)]
        if duration_s is not None:
            args += ["--duration-s", str(duration_s)]
        if reset_at_s is not None:
            args += ["--reset-at-s", str(reset_at_s)]
        if noise_at_s is not None:
            args += ["--noise-at-s", str(noise_at_s)]
        args += ["--realtime"] if realtime else []
        args += [] if dtr_reset else ["--no-dtr-reset"]
        args += [] if tendon else ["--no-tendon"]
        self.args = args
        self.proc: subprocess.Popen[str] | None = None
        self.port = ""

    def __enter__(self) -> BoardEmulator:
        piped = self.adc_pipe is not None
        self.proc = subprocess.Popen(
            self.args,
            stdin=subprocess.PIPE if piped else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        if piped:  # the harness reads its first trace lines before it opens the pty
            assert self.proc.stdin is not None and self.adc_pipe is not None
            self.proc.stdin.write(self.adc_pipe)
            self.proc.stdin.close()
        assert self.proc.stdout is not None
        for line in self.proc.stdout:  # simavr prints what it loaded, then the harness its pty
            if line.startswith("pty "):
                self.port = line.split(None, 1)[1].strip()
                break
        if not self.port:
            raise RuntimeError(f"board_sim gave no pty: {self.proc.communicate()[1]}")
        return self

    def wait(self, timeout_s: float = 120.0) -> Events:
        """Wait for the harness to finish (``duration_s``) and return its events."""
        assert self.proc is not None
        self.proc.wait(timeout=timeout_s)
        return self.events()

    def close(self) -> None:
        """Stop the harness (SIGTERM: it writes its summary and closes the pty)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)

    def __exit__(self, *exc: object) -> None:
        self.close()

    def events(self) -> Events:
        ev = Events()
        for line in self.log_path.read_text().splitlines():
            kind, *rest = line.split()
            if kind == "line":
                ev.line_cycles.append(int(rest[0]))
            elif kind == "start":
                ev.start_cycles.append(int(rest[0]))
            elif kind == "busy":
                ev.busy.append((int(rest[0]), int(rest[1])))
            elif kind == "reset":
                ev.resets.append((int(rest[0]), rest[1]))
            elif kind == "hxread":
                ev.hx_reads.setdefault(int(rest[0]), []).append((int(rest[1]), int(rest[2])))
            elif kind == "adc":
                ev.adc.append((int(rest[0]), int(rest[1])))
            elif kind == "summary":
                ev.summary = dict(item.split("=", 1) for item in rest)
        return ev
