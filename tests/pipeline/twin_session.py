"""One short twin session captured, extracted and aligned once per test run (shared by the
extract and align tests: capturing is the expensive part).

About 12 simulated seconds: a rest, a 0 -> 120 -> 0 sweep in 40 deg steps and one press on the
hard surface, with every clock effect on: the board's ``micros()`` wraps (its modulus lowered to
60 s, so it wraps 4.3 s in) and restarts at 0 when the board reboots at 8 s, and the motors'
Realtime Tick wraps about 5.7 s in (seed 2 draws an offset of 27 s).
"""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path
from typing import Any

from pipeline import align, capture, extract
from pipeline.config import compose

PHASES = (
    "protocol.phases=[{kind:rest,duration_s:1.5},"
    "{kind:sweep,total_deg:[0,120],step_deg:40,dwell_s:0.3,move_s:0.6},"
    "{kind:press,mcp_deg:[30],surfaces:[hard],depth_mm:[0,4],frequencies_hz:[0.25],"
    "dwell_s:0.3,move_s:0.6}]"
)
CLOCKS = ["rig.seed=2", "rig.board.clock_wrap_us=60000000", "rig.twin.clocks.board_reset_at_s=8"]
SESSION = "tw"


def overrides(root: Path, *extra: str) -> list[str]:
    """Paths under ``root`` and the short protocol, plus ``extra``."""
    paths = [f"paths.{k}={root / k}" for k in ("raw", "interim", "processed")]
    return [*paths, PHASES, *CLOCKS, "extract.progress=false", *extra]


@functools.lru_cache(maxsize=1)
def twin_session() -> dict[str, Any]:
    """Capture, extract and align the session once; return paths, summaries and the config."""
    root = Path(tempfile.mkdtemp(prefix="fibercal-align-"))
    atexit.register(shutil.rmtree, root, True)
    cfg = compose(overrides(root, f"session={SESSION}"))
    cap = capture.run(cfg)
    ext = extract.run(cfg)["sessions"][SESSION]
    rep = align.run(cfg)["sessions"][SESSION]
    return {"root": root, "cfg": cfg, "capture": cap, "extract": ext, "align": rep}
