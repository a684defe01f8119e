"""Simulated time: the host clock that never sleeps, device clocks with drift, USB latency.

See docs/twin.md, "The world and its clocks", and docs/design.md §2 (the two clocks of every
sample).
"""

from __future__ import annotations

import numpy as np

from rig.twin.config import TwinClocks

#: Simulated host monotonic time at which a twin session begins (arbitrary, like a real boot).
HOST_EPOCH_NS = 1_000_000_000


class TwinClock:
    """Host monotonic clock of the twin: ``sleep_until_ns`` only moves time forward.

    Implements :class:`rig.interfaces.Clock`. Devices read the world up to :meth:`now_ns`.
    """

    def __init__(self, start_ns: int = HOST_EPOCH_NS) -> None:
        self._now_ns = int(start_ns)

    def now_ns(self) -> int:
        """Current simulated host time, ns."""
        return self._now_ns

    def sleep_until_ns(self, t_ns: int) -> None:
        """Advance simulated time to ``t_ns`` (never backwards); returns at once."""
        self._now_ns = max(self._now_ns, int(t_ns))

    def advance_s(self, dt_s: float) -> None:
        """Advance simulated time by ``dt_s`` seconds."""
        self.sleep_until_ns(self._now_ns + round(dt_s * 1e9))


class DeviceClock:
    """A device's own clock: ``device = offset + (t - t_ref) * (1 + drift)``, wrapping.

    Parameters
    ----------
    offset
        Device reading at host time ``t_ref_ns``, in device units.
    drift_ppm
        Rate error of the device's oscillator, parts per million (signed).
    units_per_s
        Device units per second (1e6 for microseconds, 1e3 for milliseconds).
    t_ref_ns
        Host time at which the device reads ``offset``.
    wrap
        Modulus of the counter (``2**32`` for Arduino ``micros()``), or ``None``.
    """

    def __init__(
        self,
        offset: float,
        drift_ppm: float,
        units_per_s: float,
        t_ref_ns: int,
        wrap: int | None = None,
    ) -> None:
        self.offset = float(offset)
        self.drift_ppm = float(drift_ppm)
        self.units_per_s = float(units_per_s)
        self.t_ref_ns = int(t_ref_ns)
        self.wrap = wrap

    @property
    def rate(self) -> float:
        """Device seconds per true second."""
        return 1.0 + self.drift_ppm * 1e-6

    def read(self, t_ns: int) -> int:
        """Device counter at true host time ``t_ns`` (integer, wrapped)."""
        value = self.offset + (t_ns - self.t_ref_ns) * 1e-9 * self.units_per_s * self.rate
        out = int(np.floor(value))
        return out % self.wrap if self.wrap else out

    def mapping(self) -> dict[str, float]:
        """The true mapping, for the ground truth (``offset``, ``drift_ppm``, ``t_ref_ns``)."""
        return {"offset": self.offset, "drift_ppm": self.drift_ppm, "t_ref_ns": self.t_ref_ns}


def draw_drift_ppm(cfg_range: list[float], rng: np.random.Generator, enabled: bool) -> float:
    """Drift with magnitude uniform in ``cfg_range`` and a random sign; 0 when disabled."""
    if not enabled:
        return 0.0
    magnitude = rng.uniform(cfg_range[0], cfg_range[1])
    return float(magnitude if rng.random() < 0.5 else -magnitude)


def draw_offset(cfg_range: list[float], rng: np.random.Generator, enabled: bool) -> float:
    """Offset uniform in ``cfg_range``; 0 when disabled."""
    return float(rng.uniform(cfg_range[0], cfg_range[1])) if enabled else 0.0


class UsbLatency:
    """One-sided receive latency: ``min + gamma``, capped, and never reordering a stream."""

    def __init__(self, cfg: TwinClocks, rng: np.random.Generator) -> None:
        self._cfg = cfg
        self._rng = rng
        self._last_ns: int | None = None

    def receive_ns(self, sent_ns: int) -> int:
        """Host receive time of a message sent at true time ``sent_ns``."""
        c = self._cfg
        if not c.enabled:
            out = int(sent_ns)
        else:
            extra_mean = max(c.usb_latency_mean_ms - c.usb_latency_min_ms, 1e-9)
            extra = self._rng.gamma(c.usb_latency_shape, extra_mean / c.usb_latency_shape)
            latency_ms = min(c.usb_latency_min_ms + extra, c.usb_latency_max_ms)
            out = int(sent_ns + round(latency_ms * 1e6))
        # A serial/USB stream delivers in order: a late message holds back the next one.
        if self._last_ns is not None and out < self._last_ns:
            out = self._last_ns
        self._last_ns = out
        return out
