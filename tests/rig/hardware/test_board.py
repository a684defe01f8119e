"""SerialBoard with real pyserial against a pty peer writing the board's line protocol."""

from __future__ import annotations

import dataclasses
import time

import pytest

from rig.config import RigConfig
from rig.hardware.board import SerialBoard, parse_line
from rig.interfaces import DeviceError, SensorBoard
from tests.helpers.dxl_peer import wait_until
from tests.helpers.line_peers import PtyPeer


def make_board(cfg: RigConfig, peer: PtyPeer, **hw: object) -> SerialBoard:
    assert cfg.hardware is not None
    return SerialBoard(cfg.board, dataclasses.replace(cfg.hardware, board_port=peer.port, **hw))


def drain(board: SerialBoard, n: int, timeout_s: float = 2.0) -> list:
    out: list = []
    assert wait_until(lambda: bool(out.extend(board.read())) or len(out) >= n, timeout_s), out
    return out


def test_resync_after_garbage_with_exact_counts(hw_cfg: RigConfig) -> None:
    with PtyPeer() as peer:
        board = make_board(hw_cfg, peer)
        assert isinstance(board, SensorBoard)
        peer.write_later(peer.hello())
        board.start()
        try:
            bad3 = bytearray(peer.sample(3))
            bad3[-4] ^= 0x01  # flip one checksum digit
            stream = (
                peer.sample(0)
                + peer.sample(1)
                + peer.sample(2)
                + bytes(bad3)  # corrupt: bad checksum
                + peer.sample(4)
                + peer.sample(5)
                # seq 6 never sent
                + b"\x00\xffjunk"  # 6 noise bytes glued to the next line
                + peer.sample(7)
                + b"garbage line\r\n"  # 12 noise bytes
                + peer.sample(8)
                + peer.line("F,9,abc,1,2,3")  # corrupt: valid checksum, malformed field
                + peer.sample(10)
            )
            # Dribble the bytes in odd-sized pieces so lines straddle reads.
            for i in range(0, len(stream), 7):
                peer.write(stream[i : i + 7])
            samples = drain(board, 8)
            assert [s.seq for s in samples] == [0, 1, 2, 4, 5, 7, 8, 10]
            s7 = samples[5]
            assert (s7.device_time_us, s7.photodiode_counts) == (35000, 512)
            assert (s7.force_x_n, s7.force_z_n, s7.tendon_force_n) == (0.07, -0.14, 0.21)
            stats = board.stats
            assert stats["received"] == 8
            assert stats["corrupt"] == 2
            assert stats["missing"] == 3  # 3 (corrupt), 6 (dropped), 9 (malformed)
            assert stats["discarded_bytes"] == 6 + 12
            assert stats["duplicate"] == 0 and stats["resets"] == 0
            assert board.hello == ["H", "fibercal_board", "2.0.0", "200", "4", "7"]
            assert board.tendon_fitted
        finally:
            board.stop()


def test_seq_wrap_duplicates_and_reboot(hw_cfg: RigConfig) -> None:
    with PtyPeer() as peer:
        board = make_board(hw_cfg, peer)
        peer.write_later(peer.hello())
        board.start()
        try:
            peer.write(peer.sample(65534) + peer.sample(65535) + peer.sample(0) + peer.sample(2))
            peer.write(peer.sample(2))  # duplicate
            peer.write(peer.hello() + peer.sample(0) + peer.sample(1))  # board rebooted
            samples = drain(board, 6)
            assert [s.seq for s in samples] == [65534, 65535, 0, 2, 0, 1]
            stats = board.stats
            assert (stats["missing"], stats["duplicate"], stats["resets"]) == (1, 1, 1)
        finally:
            board.stop()


def test_read_never_blocks_and_stall_age_grows(hw_cfg: RigConfig) -> None:
    with PtyPeer() as peer:
        board = make_board(hw_cfg, peer)
        peer.write_later(peer.hello() + peer.sample(0))
        board.start()
        try:
            drain(board, 1)
            t0 = time.perf_counter()
            for _ in range(100):
                assert board.read() == []
            assert time.perf_counter() - t0 < 0.05  # 100 empty reads, no port wait
            time.sleep(0.15)
            assert board.last_sample_age_s() >= 0.15
            peer.write(peer.sample(1))
            drain(board, 1)
            assert board.last_sample_age_s() < 0.1
        finally:
            board.stop()


def test_silent_port_fails_start_within_timeout(hw_cfg: RigConfig) -> None:
    with PtyPeer() as peer:
        board = make_board(hw_cfg, peer, board_start_timeout_s=0.3)
        peer.write_later(b"\x00\x13 noise at the wrong baud rate \xfe\r\n")
        t0 = time.monotonic()
        with pytest.raises(DeviceError, match=rf"sensor board {peer.port}: no valid line"):
            board.start()
        assert time.monotonic() - t0 < 1.0
        board.stop()


def test_unplug_raises_after_queued_samples(hw_cfg: RigConfig) -> None:
    with PtyPeer() as peer:
        board = make_board(hw_cfg, peer)
        peer.write_later(peer.hello())
        board.start()
        try:
            peer.write(peer.sample(0) + peer.sample(1))
            assert wait_until(lambda: board.stats["received"] == 2)
            peer.unplug()
            assert [s.seq for s in board.read()] == [0, 1]  # nothing recorded is lost
            assert wait_until(lambda: board._error is not None)
            with pytest.raises(DeviceError, match=rf"sensor board {peer.port}"):
                board.read()
        finally:
            board.stop()
            board.stop()


def test_parse_line_rejects_bad_checksum() -> None:
    with pytest.raises(ValueError, match="checksum"):
        parse_line(b"$F,1,2,3,4,5*00")
