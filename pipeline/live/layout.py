"""The Foxglove layout shipped in ``docs/foxglove/fibercal.json``, built from foxglove-sdk's types.

``python -m pipeline.live.layout`` writes it again (``--check``: fails if the file differs).
Panels: the camera with the markers drawn (and the raw frames in a second tab); the light
(photodiode counts) and the load cells; the tendons (motor ticks, commands dashed, present loads);
the total angle and the fingertip force, each estimate with its 95 % band against the camera's
labels and the twin's truth; and the events and protocol phases over time. Topics and fields are
those of the recording (:data:`pipeline.recording.TOPICS`) and the live view
(:data:`pipeline.live.topics.LIVE_TOPICS`); a recording opened in Foxglove fills every panel
but the live-only ones (annotated frames, estimates, labels, live truth).
"""

from __future__ import annotations

import sys
from pathlib import Path

import foxglove.layouts as fl

from pipeline.live import topics as lt
from pipeline.recording import records as rec

#: Where the layout lives in the repository.
LAYOUT_PATH = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "fibercal.json"


def _series(value: str, label: str, **style: object) -> fl.PlotSeries:
    return fl.PlotSeries(value=value, label=label, enabled=True, **style)  # type: ignore[arg-type]


def _plot(title: str, series: list[fl.PlotSeries], y_label: str) -> fl.PlotPanel:
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(
            paths=series,
            show_legend=True,
            legend_display="top",
            is_synced=True,
            y_axis_label=y_label,
        ),
    )


def _band(topic: str, target: str, label: str, colour: str) -> list[fl.PlotSeries]:
    base = f"{topic}.{target}"
    band = {"color": colour, "line_style": "dotted", "line_size": 1.0}
    return [
        _series(f"{base}.value", f"{label} estimate", color=colour, line_size=1.5),
        _series(f"{base}.lo", "95 % band (low)", **band),
        _series(f"{base}.hi", "95 % band (high)", **band),
    ]


def build_layout() -> fl.Layout:
    """The fibercal layout."""
    images = fl.TabContainer(
        tabs=[
            fl.TabItem(
                title="markers",
                content=fl.ImagePanel(
                    title="camera: markers and joint angles",
                    config=fl.ImageConfig(
                        image_mode=fl.ImageModeConfig(image_topic=lt.TOPIC_ANNOTATED)
                    ),
                ),
            ),
            fl.TabItem(
                title="camera",
                content=fl.ImagePanel(
                    title="camera (as recorded)",
                    config=fl.ImageConfig(
                        image_mode=fl.ImageModeConfig(
                            image_topic=rec.TOPIC_COLOR, calibration_topic=rec.TOPIC_CALIBRATION
                        )
                    ),
                ),
            ),
        ]
    )
    events = fl.StateTransitionsPanel(
        title="events and phases",
        config=fl.StateTransitionsConfig(
            paths=[
                fl.StateTransitionsSeries(value=f"{rec.TOPIC_PHASE}.name", label="phase"),
                fl.StateTransitionsSeries(value=f"{rec.TOPIC_EVENTS}.code", label="event"),
                fl.StateTransitionsSeries(value=f"{rec.TOPIC_EVENTS}.level", label="level"),
                fl.StateTransitionsSeries(value=f"{lt.TOPIC_LABELS}.label_ok", label="label ok"),
            ],
            is_synced=True,
            show_points=True,
        ),
    )
    last_event = fl.RawMessagesPanel(
        title="last event", config=fl.RawMessagesConfig(topic_path=rec.TOPIC_EVENTS)
    )
    b, m = rec.TOPIC_BOARD, rec.TOPIC_MOTOR_STATE
    cmd = rec.TOPIC_MOTOR_COMMAND
    light = _plot(
        "light",
        [_series(f"{b}.photodiode_counts", "photodiode (ADC counts)", color="#f5c542")],
        "counts",
    )
    cells = _plot(
        "load cells",
        [
            _series(f"{b}.force_x_n", "tip x"),
            _series(f"{b}.force_z_n", "tip z"),
            _series(f"{b}.tendon_force_n", "tendon"),
        ],
        "N",
    )
    dashed = {"line_style": "dashed"}
    tendons = _plot(
        "tendons",
        [
            _series(f"{m}.flexor_ticks", "flexor", color="#1f77b4"),
            _series(f"{m}.extensor_ticks", "extensor", color="#ff7f0e"),
            _series(f"{cmd}.flexor_ticks", "flexor command", color="#1f77b4", **dashed),
            _series(f"{cmd}.extensor_ticks", "extensor command", color="#ff7f0e", **dashed),
        ],
        "ticks from rest",
    )
    loads = _plot(
        "motor loads",
        [
            _series(f"{m}.flexor_load", "flexor", color="#1f77b4"),
            _series(f"{m}.extensor_load", "extensor", color="#ff7f0e"),
        ],
        "0.1 % of stall",
    )
    total = _plot(
        "total angle: estimate vs labels",
        [
            *_band(lt.TOPIC_ESTIMATES, "theta_total_deg", "total", "#2ca02c"),
            _series(f"{lt.TOPIC_LABELS}.theta_total_deg", "camera label", color="#d62728"),
            _series(f"{lt.TOPIC_TRUTH}.theta_total_deg", "twin truth", color="#7f7f7f"),
        ],
        "deg",
    )
    force = _plot(
        "fingertip force: estimate vs truth",
        [
            *_band(lt.TOPIC_ESTIMATES, "force_n", "force", "#9467bd"),
            _series(f"{lt.TOPIC_TRUTH}.force_n", "twin truth", color="#7f7f7f"),
        ],
        "N",
    )

    def column(*panels: fl.BasePanel | fl.TabContainer, sizes: tuple[float, ...]) -> fl.SplitItem:
        items = [fl.SplitItem(proportion=s, content=p) for p, s in zip(panels, sizes, strict=True)]
        return fl.SplitItem(content=fl.SplitContainer(direction="column", items=items))

    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                column(images, events, last_event, sizes=(3.0, 1.5, 1.0)),
                column(light, cells, tendons, loads, sizes=(1.0, 1.0, 1.0, 1.0)),
                column(total, force, sizes=(1.0, 1.0)),
            ],
        )
    )


def layout_json() -> str:
    """The layout as the file holds it: indented JSON with a final newline."""
    import json

    return json.dumps(json.loads(build_layout().to_json()), indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write ``docs/foxglove/fibercal.json``; with ``--check``, only compare (1 if it differs)."""
    args = sys.argv[1:] if argv is None else argv
    text = layout_json()
    if "--check" in args:
        same = LAYOUT_PATH.exists() and LAYOUT_PATH.read_text() == text
        print(f"{LAYOUT_PATH}: {'up to date' if same else 'differs from pipeline/live/layout.py'}")
        return 0 if same else 1
    LAYOUT_PATH.parent.mkdir(parents=True, exist_ok=True)
    LAYOUT_PATH.write_text(text)
    print(f"wrote {LAYOUT_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
