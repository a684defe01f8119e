"""A writer of ``models/`` that kills itself (SIGKILL) at one step of publishing a version.

Usage: ``python -m tests.helpers.publish_child <writer> <step> <args...>``, ``<step>`` one of
:data:`STEPS` (``none``: not killed; ``moved-aside`` also turns off ``renameat2``), ``<writer>``
one of ``export <override>...``, ``calibrate <base version folder> <session>`` (a stand-in fit,
:func:`standin_fit`) or ``tactile <models dir> <p1>`` (a tilt fit of slope ``p1``).
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pipeline.publish as publish

STEPS = ("created", "written", "verified", "swapped", "moved-aside", "published")


def standin_fit(n_knots: int = 4) -> dict:
    """A session fit of a zero curve over 0-200 (what an empty routine gives), as JSON."""
    from rig.estimator.session_calibration import SessionFit

    k = 2 * n_knots
    cov = tuple(tuple(1.0 if i == j else 0.0 for j in range(k)) for i in range(k))
    knots = tuple(200.0 * i / (n_knots - 1) for i in range(n_knots))
    return SessionFit(knots, (0.0,) * k, cov, 0.5, "camera", 0, 0).to_json()


def main(argv: list[str]) -> None:
    writer, step, *args = argv
    if step == "moved-aside":
        publish._exchange_supported = False
    if step != "none":

        def checkpoint(name: str) -> None:
            if name == step:
                os.kill(os.getpid(), signal.SIGKILL)

        publish._checkpoint = checkpoint
    if writer == "export":
        from pipeline import export
        from pipeline.config import compose

        export.run(compose(args))
    elif writer == "calibrate":
        from pipeline.calibrate import write_adapted

        write_adapted(Path(args[0]), args[1], "camera", standin_fit(), {"rows": 0})
    elif writer == "tactile":
        from pipeline.tactile.tilt_fit import export_fit, load_protocol
        from rig.controllers.grasp.tactile_fit import TactileFit

        fit = TactileFit(float(args[1]), 1.0, 0.01, (0.0, 10.0), 20, "stand-in")
        export_fit(fit, args[0], 0, load_protocol())
    else:
        raise SystemExit(f"unknown writer {writer!r}")


if __name__ == "__main__":
    main(sys.argv[1:])
