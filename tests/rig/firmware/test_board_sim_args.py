"""The simavr harness's own door: its arguments checked before the emulation starts, and an exit
status that says when the AVR crashed or stopped.

The crashing programs are real AVR code, built here with avr-gcc for the Uno's ATmega328P: one
calls a function past the end of the 32 KiB flash (simavr reports the core crashed), one sleeps
with interrupts off (the core can never wake: simavr reports it done).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from tests.helpers.board_emulator import ELF, HARNESS

pytestmark = pytest.mark.usefixtures("firmware")

PROGRAMS = {
    "past_flash": """
int main(void) {
  void (*past_the_flash)(void) = (void (*)(void))0x7fff;  /* a word address past 32 KiB */
  past_the_flash();
  for (;;) {}
}
""",
    "asleep": """
#include <avr/interrupt.h>
#include <avr/sleep.h>
int main(void) { cli(); sleep_mode(); for (;;) {} }
""",
}


def _run(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(HARNESS), *args], capture_output=True, text=True, timeout=timeout_s, check=False
    )


def _build(tmp_path: Path, name: str) -> Path:
    src, elf = tmp_path / f"{name}.c", tmp_path / f"{name}.elf"
    src.write_text(PROGRAMS[name])
    subprocess.run(["avr-gcc", "-mmcu=atmega328p", "-Os", "-o", str(elf), str(src)], check=True)
    return elf


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--duration-s", "abc"], "board_sim: --duration-s: 'abc' is not a number of seconds"),
        (["--duration-s", "-3"], "board_sim: --duration-s: must be > 0 s, got -3"),
        (["--duration-s", "0"], "board_sim: --duration-s: must be > 0 s, got 0"),
        (["--duration-s", "1e999"], "board_sim: --duration-s: '1e999' is not a number of seconds"),
        (["--duration-s", "2s"], "board_sim: --duration-s: '2s' is not a number of seconds"),
        (["--reset-at-s", "nan"], "board_sim: --reset-at-s: 'nan' is not a number of seconds"),
        (["--noise-at-s", "-1"], "board_sim: --noise-at-s: must be >= 0 s, got -1"),
    ],
)
def test_a_bad_time_is_refused_before_the_emulation_starts(args: list[str], message: str) -> None:
    out = _run(str(ELF), *args)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [message]
    assert "pty " not in out.stdout  # refused before the pseudo-terminal was opened


def test_the_firmware_run_for_its_duration_exits_0(tmp_path: Path) -> None:
    log = tmp_path / "board_sim.log"
    out = _run(str(ELF), "--duration-s", "0.2", "--log", str(log))
    assert out.returncode == 0, out.stderr
    assert "stopped_by=duration" in log.read_text().splitlines()[-1]


@pytest.mark.parametrize(
    ("name", "said", "stopped_by"),
    [
        ("past_flash", "the AVR crashed at", "firmware-crashed"),
        ("asleep", "the AVR stopped running (asleep with interrupts off) at", "firmware-done"),
    ],
)
def test_an_avr_that_crashes_or_stops_exits_1(tmp_path, name, said, stopped_by) -> None:
    log = tmp_path / "board_sim.log"
    out = _run(str(_build(tmp_path, name)), "--duration-s", "5", "--log", str(log))
    assert out.returncode == 1
    (line,) = [ln for ln in out.stderr.splitlines() if ln.startswith("board_sim:")]
    assert line.startswith(f"board_sim: {said} ")
    # Its summary is still written, saying why it stopped (long before the 5 s).
    summary = log.read_text().splitlines()[-1]
    assert summary.startswith("summary ") and f"stopped_by={stopped_by}" in summary
