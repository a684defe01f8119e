"""The firmware tests need the AVR toolchain and simavr; CI installs them (``.ci/run``)."""

from __future__ import annotations

import pytest

from tests.helpers.board_emulator import build_firmware, missing_toolchain


@pytest.fixture(scope="session")
def firmware() -> None:
    """``make firmware`` once per session; skip, naming the packages, without the toolchain."""
    missing = missing_toolchain()
    if missing:
        pytest.skip(
            f"firmware toolchain not installed ({', '.join(missing)}): apt-get install gcc-avr "
            "avr-libc arduino-mk arduino-core-avr simavr libsimavr-dev"
        )
    build_firmware()
