"""Tiled JPEG encoding: re-encode only the tiles a frame changes, splice the rest from a cache.

Byte for byte the stream a full encode gives. Why that holds: docs/twin.md, "The camera and its
frames".
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

#: MCU width and height (px) per chroma sampling: the luma block (8 px) times the chroma
#: subsampling factor in each direction.
MCU_PX = {"4:2:0": (16, 16), "4:2:2": (16, 8), "4:4:4": (8, 8)}
_RST = [bytes([0xFF, 0xD0 + k]) for k in range(8)]
_RST_RE = re.compile(b"\xff[\xd0-\xd7]")
_EOI = b"\xff\xd9"


@dataclass
class Encoded:
    """A restart-coded JPEG split into its header and its intervals (row-major tiles)."""

    header: bytes
    segments: list[bytes]

    def __post_init__(self) -> None:
        parts = [self.header]
        for k, seg in enumerate(self.segments):
            parts += [seg, _RST[k % 8]]
        parts[-1] = _EOI  # no restart marker after the last interval
        #: The stream as a list, so splicing replaces items and joins once.
        self.parts = parts


def _split(data: bytes) -> Encoded:
    sos = data.find(b"\xff\xda")
    length = int.from_bytes(data[sos + 2 : sos + 4], "big")
    start = sos + 2 + length
    assert data.endswith(_EOI), "JPEG without EOI"
    return Encoded(data[:start], _RST_RE.split(data[start:-2]))


class TiledJpeg:
    """Encoder of ``width x height`` frames in ``tile_px``-wide restart intervals.

    Parameters
    ----------
    cv2
        The OpenCV module (imported lazily by the camera).
    quality
        JPEG quality, 1-100.
    width, height
        Frame size; tiling needs ``width % tile_px == 0`` and ``height % mcu_h_px == 0``.
    tile_px
        Tile width in pixels, a multiple of the MCU width.
    chroma_subsampling
        ``"4:2:2"`` (the Azure Kinect's MJPG), ``"4:2:0"`` or ``"4:4:4"``.
    """

    def __init__(
        self,
        cv2: Any,
        quality: int,
        width: int,
        height: int,
        tile_px: int = 160,
        chroma_subsampling: str = "4:2:2",
    ):
        self.cv2 = cv2
        self.tile_px = tile_px
        self.width, self.height = width, height
        self.mcu_w_px, self.mcu_h_px = MCU_PX[chroma_subsampling]
        self.cols = width // tile_px
        self.rows = height // self.mcu_h_px
        self.tiled = (
            width % tile_px == 0 and height % self.mcu_h_px == 0 and tile_px % self.mcu_w_px == 0
        )
        sampling = {
            "4:2:0": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
            "4:2:2": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
            "4:4:4": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
        }[chroma_subsampling]
        self.params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        self.params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling]
        if self.tiled:
            self.params += [cv2.IMWRITE_JPEG_RST_INTERVAL, tile_px // self.mcu_w_px]

    def encode(self, img: np.ndarray) -> bytes:
        """Encode a whole frame."""
        ok, buf = self.cv2.imencode(".jpg", img, self.params)
        if not ok:  # pragma: no cover - OpenCV refusing a valid uint8 image
            raise RuntimeError("camera: JPEG encoding failed")
        return buf.tobytes()

    def split(self, img: np.ndarray) -> Encoded:
        """Encode a background once for splicing."""
        enc = _split(self.encode(img))
        assert len(enc.segments) == self.rows * self.cols, "unexpected restart layout"
        return enc

    def tile_box(self, lo_px: np.ndarray, hi_px: np.ndarray) -> tuple[int, int, int, int] | None:
        """Tile-aligned ``(row0, row1, col0, col1)`` (MCU rows, tile columns, end-exclusive)
        covering the pixel box ``[lo, hi]``, clipped to the frame; ``None`` if it is empty."""
        c0 = max(int(np.floor(lo_px[0] / self.tile_px)), 0)
        c1 = min(int(np.floor(hi_px[0] / self.tile_px)) + 1, self.cols)
        r0 = max(int(np.floor(lo_px[1] / self.mcu_h_px)), 0)
        r1 = min(int(np.floor(hi_px[1] / self.mcu_h_px)) + 1, self.rows)
        return (r0, r1, c0, c1) if r1 > r0 and c1 > c0 else None

    def splice(self, base: Encoded, patch: np.ndarray | None, box: tuple[int, ...] | None) -> bytes:
        """The frame equal to ``base`` with the tiles of ``box`` replaced by ``patch``."""
        parts = base.parts
        if patch is not None and box is not None:
            r0, r1, c0, c1 = box
            sub = _split(self.encode(patch)).segments
            parts = list(parts)
            width = c1 - c0
            for r in range(r1 - r0):
                first = (r0 + r) * self.cols + c0
                # parts = [header, seg0, RST, seg1, RST, ..., segN, EOI]: segment k at 1 + 2k.
                parts[1 + 2 * first : 1 + 2 * (first + width) : 2] = sub[
                    r * width : (r + 1) * width
                ]
        return b"".join(parts)
