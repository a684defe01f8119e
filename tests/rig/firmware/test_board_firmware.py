"""fibercal_board.ino, built with arduino-mk, running in simavr against the host driver.

The harness (rig/firmware/sim/board_sim.c) drives ADC0 from the twin's photodiode volts and
three HX711s from a count trace, and bridges the UART to a pty that the unchanged
:class:`rig.hardware.board.SerialBoard` opens with pyserial. Timing is measured in emulated
cycles (16 MHz), never on the wall clock.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from rig.config import RigConfig, load_rig_config
from rig.hardware.board import SerialBoard
from rig.interfaces import BoardSample, DeviceError
from tests.helpers.board_emulator import (
    BUILD,
    F_CPU_HZ,
    HEX,
    BoardEmulator,
    Events,
    twin_voltage_trace,
    write_trace,
)

pytestmark = pytest.mark.usefixtures("firmware")

#: Firmware constants that are not rig numbers: the HX711 calibration as an integer ratio and
#: the saturation that keeps it in 32 bits (fibercal_board.ino).
HX_MN_NUM, HX_MN_DEN, HX_MAX_COUNTS = 238, 10000, 8388607
STREAM_S = 2.6  # emulated: ~0.6 s of boot and tare, then ~2 s of samples


@pytest.fixture(scope="module")
def cfg() -> RigConfig:
    return load_rig_config("hardware")


def board_for(cfg: RigConfig, port: str, **board: object) -> SerialBoard:
    assert cfg.hardware is not None
    # Emulation runs at about wall speed on a free core: allow a loaded machine 10x for boot.
    hw = dataclasses.replace(cfg.hardware, board_port=port, board_start_timeout_s=20.0)
    return SerialBoard(dataclasses.replace(cfg.board, **board), hw)


def read_until_closed(board: SerialBoard, timeout_s: float = 120.0) -> tuple[list, DeviceError]:
    """Read until the pty closes; return the samples and the error that ended the stream."""
    out: list[BoardSample] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            out.extend(board.read())
        except DeviceError as exc:
            return out, exc
        time.sleep(0.01)
    raise AssertionError("the emulator's pty never closed")


def hx_trace_rows(seed: int = 3) -> np.ndarray:
    """Counts for x, z and tendon, a new value every 50 ms, including both 24-bit extremes."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, STREAM_S + 1.0, 0.05)
    counts = rng.integers(-400_000, 400_000, size=(t.size, 3))
    counts[30] = (8_388_607, -8_388_608, 0)  # saturate both ways mid-stream (1.5 s)
    counts[31] = (-1, 1, -8_000_000)
    return np.column_stack([t, counts])


@dataclasses.dataclass
class StreamRun:
    samples: list[BoardSample]
    end: DeviceError
    events: Events
    hello: list[str] | None
    tendon_fitted: bool
    stats: dict[str, int]
    volts: np.ndarray


@pytest.fixture(scope="module")
def stream(cfg: RigConfig, tmp_path_factory: pytest.TempPathFactory, firmware: None) -> StreamRun:
    """One emulated session: the host opens the pty (a DTR reset), reads until the pty closes."""
    work = tmp_path_factory.mktemp("board_stream")
    volts = twin_voltage_trace(seed=1, duration_s=STREAM_S)
    adc = write_trace(work / "adc.txt", volts, "{:.6f} {:.6f}")
    hx = write_trace(work / "hx.txt", hx_trace_rows(), "{:.3f} {:.0f} {:.0f} {:.0f}")
    with BoardEmulator(work, adc_trace=adc, hx711_trace=hx, duration_s=STREAM_S) as emu:
        board = board_for(cfg, emu.port)
        board.start()
        try:
            samples, end = read_until_closed(board)
            stats, hello, tendon = board.stats, board.hello, board.tendon_fitted
        finally:
            board.stop()
        events = emu.wait()
    return StreamRun(samples, end, events, hello, tendon, stats, volts)


def _after_reset(cycles: list[int], reset_cycle: int) -> list[int]:
    return [c for c in cycles if c > reset_cycle]


def test_hex_and_elf_are_built() -> None:
    assert (BUILD / "fibercal_board.elf").stat().st_size > 0
    assert HEX.read_text().startswith(":")  # Intel HEX, what avrdude flashes


def test_hello_matches_the_config(stream: StreamRun, cfg: RigConfig) -> None:
    assert stream.hello == [
        "H",
        "fibercal_board",
        cfg.board.firmware_version,
        str(round(cfg.board.rate_hz)),
        str(cfg.board.moving_average_n),
        "7",  # x, z and tendon cells all answered
    ]
    assert stream.tendon_fitted and stream.samples[0].tendon_force_n is not None


def test_rate_is_200_hz_in_emulated_time(stream: StreamRun, cfg: RigConfig) -> None:
    dtr = [c for c, why in stream.events.resets if why == "dtr"]
    assert len(dtr) == 1  # opening the port reset the board, once
    # '$' of each sample line: written when the sample is taken (the UART is idle by then).
    starts = _after_reset(stream.events.start_cycles, dtr[0])[1:]  # after the hello
    assert len(starts) > 300
    period_cycles = np.diff(starts)
    rate_hz = F_CPU_HZ / period_cycles.mean()
    assert abs(rate_hz - cfg.board.rate_hz) < 0.01 * cfg.board.rate_hz, rate_hz
    # No sample is skipped or doubled: every interval is one period, give or take the jitter
    # of HX711 reads (interrupts off, ~0.1 ms each) that land just before a sample is due.
    assert np.all(np.abs(period_cycles / (F_CPU_HZ / cfg.board.rate_hz) - 1.0) < 0.5)


def test_nothing_is_lost_when_the_pty_closes(stream: StreamRun) -> None:
    dtr = stream.events.resets[-1][0]
    sent = len(_after_reset(stream.events.line_cycles, dtr)) - 1  # every line but the hello
    assert stream.events.summary["stopped_by"] == "duration"
    assert "sensor board" in str(stream.end)  # the closed pty ends the stream with a clear error
    assert len(stream.samples) == stream.stats["received"]
    # The last line may be cut by the close; every complete one arrived, in order.
    assert sent - 1 <= len(stream.samples) <= sent
    assert [s.seq for s in stream.samples] == list(range(len(stream.samples)))
    assert stream.stats["corrupt"] == stream.stats["missing"] == 0


def test_photodiode_within_one_lsb_of_the_moving_average(stream: StreamRun, cfg: RigConfig) -> None:
    dtr = stream.events.resets[-1][0]
    t_trace, v_trace = stream.volts[:, 0], stream.volts[:, 1]
    vref_mv, n = round(cfg.board.vref_v * 1000), cfg.board.moving_average_n

    def raw_counts(t_s: np.ndarray) -> np.ndarray:
        mv = np.rint(np.interp(t_s, t_trace, v_trace) * 1000.0)
        return np.floor(mv * 1023 / vref_mv)  # simavr's transfer (the real part: 1024 / Vref)

    t0 = dtr / F_CPU_HZ
    micros = np.array([s.device_time_us for s in stream.samples], dtype=np.float64)
    raw = raw_counts(t0 + micros / 1e6)
    first = raw_counts(np.array([t0]))[0]  # setup() fills the ring with one reading at boot
    ring = np.concatenate([np.full(n - 1, first), raw])
    expected = (np.lib.stride_tricks.sliding_window_view(ring, n).sum(axis=1) + n // 2) // n
    got = np.array([s.photodiode_counts for s in stream.samples])
    assert got.max() - got.min() > 100  # the sweep moves the light: the check can fail
    assert np.max(np.abs(got - expected)) <= 1


def test_hx711_values_are_exact(stream: StreamRun) -> None:
    dtr = stream.events.resets[-1][0]
    starts = _after_reset(stream.events.start_cycles, dtr)[1:]  # '$' of each sample line
    assert len(starts) >= len(stream.samples)
    seen_extremes = set()
    for ch, attr in enumerate(("force_x_n", "force_z_n", "tendon_force_n")):
        reads = [(c, v) for c, v in stream.events.hx_reads[ch] if c > dtr]
        assert len(reads) > 16 + 100  # tare, then ~80 Hz
        tare = sum(v for _, v in reads[:16])
        offset = int(tare / 16)  # C division truncates toward zero
        cycles = np.array([c for c, _ in reads])
        for sample, start in zip(stream.samples, starts, strict=False):
            k = np.searchsorted(cycles, start) - 1  # the last conversion read before the line
            if k < 16:
                want_mn = 0  # no conversion since the tare yet
            else:
                counts = min(max(reads[k][1] - offset, -HX_MAX_COUNTS), HX_MAX_COUNTS)
                want_mn = int(counts * HX_MN_NUM / HX_MN_DEN)
                seen_extremes |= {reads[k][1]} & {8_388_607, -8_388_608}
            assert round(getattr(sample, attr) * 1000) == want_mn, (ch, sample)
    assert seen_extremes == {8_388_607, -8_388_608}


def test_sample_loop_share_of_the_period_is_reported(stream: StreamRun, cfg: RigConfig) -> None:
    """Busy-pin cycles per sample period, written to build/firmware/sample_loop.txt."""
    dtr = stream.events.resets[-1][0]
    starts = np.array(_after_reset(stream.events.start_cycles, dtr)[1:])
    period = F_CPU_HZ / cfg.board.rate_hz
    busy = np.array([(c, d) for c, d in stream.events.busy if c > starts[0]])
    per_period = np.bincount(
        np.searchsorted(starts, busy[:, 0], side="right") - 1, weights=busy[:, 1]
    )[:-1]
    share = per_period / period
    assert share.size > 300 and np.all(share > 0)
    table = (
        "| ATmega328P 16 MHz (simavr) | mean | max |\n|---|---|---|\n"
        f"| sample loop, share of the {1e3 / cfg.board.rate_hz:g} ms period | "
        f"{share.mean():.1%} | {share.max():.1%} |\n"
        f"| longest busy stretch, us | | {busy[:, 1].max() / 16:.0f} |\n"
    )
    (BUILD / "sample_loop.txt").write_text(table)
    print("\n" + table)


def test_reset_mid_stream_is_detected_and_the_stream_resumes(
    cfg: RigConfig, tmp_path: Path
) -> None:
    # Also: no tendon cell fitted, and a burst of line noise.
    with BoardEmulator(
        tmp_path, duration_s=2.6, reset_at_s=1.6, noise_at_s=1.2, tendon=False
    ) as emu:
        board = board_for(cfg, emu.port, tendon_load_cell=False)
        board.start()
        try:
            samples, _ = read_until_closed(board)
            stats = board.stats
        finally:
            board.stop()
        events = emu.wait()
    assert [why for _, why in events.resets] == ["dtr", "scheduled"]
    assert stats["resets"] == 1
    seqs = [s.seq for s in samples]
    restart = seqs.index(0, 1)  # seq starts again at 0 after the reboot's hello
    assert restart > 50 and len(seqs) - restart > 50
    assert seqs[restart:] == list(range(len(seqs) - restart))
    assert stats["missing"] == 0  # a reboot is a reset, not lost samples
    assert stats["corrupt"] == 1  # the noise's '$' line with a wrong checksum
    # Its 13 bytes without '$', plus the part of the line the reboot cut (at most one line).
    assert 13 <= stats["discarded_bytes"] <= 13 + 60
    assert all(s.tendon_force_n is None for s in samples)


def test_adc_trace_through_a_pipe(cfg: RigConfig, tmp_path: Path) -> None:
    """The photodiode volts arrive on stdin, read only as far as emulated time has got."""
    pipe = "0.0 1.0\n0.9 1.0\n0.91 4.0\n5.0 4.0\n"
    with BoardEmulator(tmp_path, adc_pipe=pipe, duration_s=1.3) as emu:
        board = board_for(cfg, emu.port)
        board.start()
        try:
            samples, _ = read_until_closed(board)
        finally:
            board.stop()
    t0 = next(c for c, why in emu.events().resets if why == "dtr") / F_CPU_HZ
    t = t0 + np.array([s.device_time_us for s in samples]) / 1e6
    adc = np.array([s.photodiode_counts for s in samples])
    before, after = adc[t < 0.89], adc[t > 0.94]
    assert before.size > 20 and after.size > 20
    assert np.all(before == 1000 * 1023 // 5000)  # 1.0 V: simavr's mV * 1023 / 5000
    assert np.all(after == 4000 * 1023 // 5000)  # 4.0 V once the average has caught up


def test_wrong_firmware_version_is_refused(cfg: RigConfig, tmp_path: Path) -> None:
    with BoardEmulator(tmp_path, duration_s=5.0) as emu:
        board = board_for(cfg, emu.port, firmware_version="1.0.0")
        with pytest.raises(DeviceError, match=r"firmware '2\.0\.0'.*firmware_version is '1\.0\.0'"):
            board.start()


def test_board_that_never_says_hello(cfg: RigConfig, tmp_path: Path) -> None:
    # No DTR reset: the board booted (and said hello) before the host opened the port.
    with BoardEmulator(tmp_path, duration_s=6.0, dtr_reset=False) as emu:
        deadline = time.monotonic() + 60
        while "line" not in emu.log_path.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert cfg.hardware is not None
        hw = dataclasses.replace(cfg.hardware, board_port=emu.port, board_start_timeout_s=2.0)
        board = SerialBoard(cfg.board, hw)
        with pytest.raises(DeviceError, match=r"samples but no hello line.*reset"):
            board.start()
