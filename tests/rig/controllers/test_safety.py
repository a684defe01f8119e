"""Controller safety: clamps and the input watchdog."""

from __future__ import annotations

import pytest

from rig.controllers.safety import CommandLimits, InputWatchdog


def test_clamp_keeps_commands_in_range_and_says_so() -> None:
    lim = CommandLimits(0.0, 5.0)
    assert lim.clamp(2.5) == (2.5, False)
    assert lim.clamp(-1.0) == (0.0, True)
    assert lim.clamp(float("nan")) == (0.0, True)
    with pytest.raises(ValueError, match="above high"):
        CommandLimits(1.0, 0.0)


def test_watchdog_trips_on_stale_and_on_invalid_input_and_stays_tripped() -> None:
    dog = InputWatchdog(timeout_s=0.1)
    dog.feed(0.0, True)
    assert dog.check(0.05) is None
    assert "stale input" in dog.check(0.2)
    dog.feed(0.25, True)
    assert dog.check(0.26) is not None  # latched
    dog2 = InputWatchdog(timeout_s=1.0, max_invalid=2)
    for t in (0.0, 0.01):
        dog2.feed(t, False, "out of training range")
    assert dog2.check(0.02) is None  # two tolerated
    dog2.feed(0.03, False, "out of training range")
    assert "out of training range at t=0.030" in dog2.check(0.04)
