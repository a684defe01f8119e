"""The live front end takes the flexor's stretch from the tendon load cell when the model was
trained that way (``align.tension_source=load_cell``), as align does."""

from __future__ import annotations

import math

import pytest

from pipeline.config import compose, validate_config
from rig.controllers.feedback.loop import EstimatorLoop
from rig.estimator.front_end import StreamingFrontEnd
from rig.kinematics import tendon_n_from_load_units
from rig.twin import make_twin_rig


def _front_end(source: str) -> StreamingFrontEnd:
    fe = StreamingFrontEnd(tendon_compliance_mm_per_n=0.35, tension_source=source)
    fe.rezero(0, 0, [800, 800], rest_loads=(10.0, -8.0), rest_tendon_force_n=1.2)
    fe.update_motors(0, 0, t_s=1.0, flexor_load=30.0, extensor_load=-8.0)
    return fe


def test_the_cell_replaces_present_load_where_it_reads() -> None:
    fe = _front_end("load_cell")
    fe.update_photodiode(700, t_s=1.0, tendon_force_n=3.2)
    assert fe.features()["flexor_stretch_mm"] == pytest.approx(0.35 * (3.2 - 1.2))
    # No cell reading: present load, as align falls back sample by sample.
    fe.update_photodiode(700, t_s=1.01, tendon_force_n=math.nan)
    from_load = 0.35 * float(tendon_n_from_load_units(30.0 - 10.0))
    assert fe.features()["flexor_stretch_mm"] == pytest.approx(from_load)


def test_present_load_by_default_whatever_the_cell_reads() -> None:
    fe = _front_end("present_load")
    fe.update_photodiode(700, t_s=1.0, tendon_force_n=3.2)
    from_load = 0.35 * float(tendon_n_from_load_units(30.0 - 10.0))
    assert fe.features()["flexor_stretch_mm"] == pytest.approx(from_load)


def test_an_unknown_source_is_refused() -> None:
    with pytest.raises(ValueError, match="tension_source"):
        StreamingFrontEnd(tension_source="strain_gauge")


def test_the_rig_loop_feeds_the_twin_cell_to_the_front_end() -> None:
    rig_cfg = validate_config(compose(["rig.seed=4"])).rig
    loop = EstimatorLoop(rig_cfg, {}, rig=make_twin_rig(rig_cfg))
    loop.front_end.tension_source = "load_cell"
    loop.start(rest_s=0.5)
    assert math.isfinite(loop.front_end.rest_tendon_force_n)
    loop.command_total(60.0)
    for _ in range(50):
        t = loop.tick()
        loop.feedback(t)
    feats = loop.front_end.features(t)
    truth = loop.truth[-1]
    # The cell's stretch is the feature's linear 0.35 mm/N on the twin's true flexor tension
    # change, within the cell's noise...
    c = rig_cfg.finger.tendon_compliance_mm_per_n
    change_n = truth["flexor_tension_n"] - loop.truth[0]["flexor_tension_n"]
    assert feats["flexor_stretch_mm"] == pytest.approx(c * change_n, abs=0.02)
    # ...while the fibre itself softens with tension (E(F), rig.fibre): it stretches more
    # than the linear figure says, an error of the feature the models learn around.
    rest = loop.truth[0]["flexor_stretch_mm"]
    assert truth["flexor_stretch_mm"] - rest > 1.1 * feats["flexor_stretch_mm"]
    loop.stop()
