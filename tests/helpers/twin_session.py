"""One short twin session captured, extracted and aligned once per test run (shared by the
extract, align, signal, read-only and orphan tests through the ``shared_twin_session``
fixture: capturing is the expensive part).

About 12 simulated seconds: a rest, a 0 -> 120 -> 0 sweep in 40 deg steps and one press on the
hard surface, with every clock effect on: the board's ``micros()`` wraps (its modulus lowered to
60 s, so it wraps 4.3 s in) and restarts at 0 when the board reboots at 8 s, and the motors'
Realtime Tick wraps about 5.7 s in (seed 2 draws an offset of 27 s).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline import align, capture, extract
from pipeline.config import compose
from tests.helpers.shared import built_once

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


def twin_session(root: Path) -> dict[str, Any]:
    """Capture, extract and align the session into ``root`` once per test run (every xdist
    worker reads the same files); return paths, the stages' summaries and the config."""

    def build(folder: Path) -> None:
        cfg = compose(overrides(folder, f"session={SESSION}"))
        summaries = {
            "capture": capture.run(cfg),
            "extract": extract.run(cfg)["sessions"][SESSION],
            "align": align.run(cfg)["sessions"][SESSION],
        }
        # The summaries are plain JSON (the stages print and write them as such).
        (folder / "summaries.json").write_text(json.dumps(summaries))

    built_once(root, build)
    summaries = json.loads((root / "summaries.json").read_text())
    return {"root": root, "cfg": compose(overrides(root, f"session={SESSION}")), **summaries}
