"""Figures of a subject's sessions: every expected figure is drawn, saved as PNG and PDF, and not blank.

The sessions are made through the library on the simulator: the demo identification, one cut
short (stopped as the fatigue step starts: it has no fatigue fit and no identified subject), and
short trials of each kind of figure (regulation with a disturbance; tracking then a set point, two
closed-loop steps in one trial; the fatigue comparison run with two controllers, which also gives
the comparisons).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from fesrun.errors import RunAborted
from fesrun.analysis.figures import (DPI, HEIGHTS_IN, WIDTH_IN, FigureWarning, contractions_comparison_figure,
                            draw_session_figures, fitness_comparison_figure, session_figures, subject_figures)
from fesrun.protocol.schema import builtin_protocol
from fesrun.experiments.identify import prepare_identify, run_identify
from fesrun.io.store import open_session
from fesrun.io.subjects import find_virtual_subject
from fesrun.experiments.trial import prepare_trial, run_trial

IDENTIFY_FIGURES = ["threshold-ramp", "push-pull", "torque-length", "activation", "pendulum", "sinusoid",
                    "fatigue-record", "fatigue-fit"]

REGULATION = """\
name: regulation-short
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop:
      name: regulation
      duration_s: 12
      set_points: [[0, 0], [2, 40]]
      disturbances: [{at_s: 8, torque_Nm: -10, duration_s: 0.1}]
      transient_s: [2, 7]
      ssrms_s: [7, 12]
"""
TRACKING = """\
name: tracking-short
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop: {name: tracking, duration_s: 6, sinusoid: {low_deg: 0, high_deg: 45, period_s: 2}}
  - closed_loop: {name: hold, duration_s: 4, set_points: [[0, 0], [1, 30]]}
"""
FATIGUE_COMPARISON = """\
name: fatigue-comparison-short
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
controller:
  nmpc: {formulation: chapter4, offset_free: false}
steps:
  - contraction: {name: before, knee_deg: 60, current_mA: saturation, settle_s: 1, duration_s: 2}
  - closed_loop:
      name: regulation
      duration_s: 10
      set_points: [[0, 0], [2, 40]]
      added_mass_kg: 6.80
      model_knows_mass: true
  - contraction: {name: after, knee_deg: 60, current_mA: saturation, settle_s: 1, duration_s: 6,
                  normalize_by: before}
"""


def _identify(subject_id: str, root, progress=None):
    prepared = prepare_identify(subject_id, protocol_path=builtin_protocol("demo"),
                                plant_path=find_virtual_subject("P1"), seed=1, subjects_dir=root / "subjects",
                                results_dir=root / "results")
    return run_identify(prepared, progress=progress)


def _trial(controller: str, text: str, root):
    protocol = root / f"{text.splitlines()[0].removeprefix('name: ')}.yaml"
    protocol.write_text(text)
    prepared = prepare_trial(controller, "P1", protocol, seed=1, subjects_dir=root / "subjects",
                             results_dir=root / "results")
    return run_trial(prepared).results_path


def _stop_at_fatigue(step, done_s, total_s):
    if step.kind == "fatigue":
        raise KeyboardInterrupt


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Return the results folder and, per session stem, the figures it must have."""
    root = tmp_path_factory.mktemp("figures")
    expected = {_identify("P1", root).results_path.stem: IDENTIFY_FIGURES}
    with pytest.raises(RunAborted) as stopped:
        _identify("P1-stopped", root, progress=_stop_at_fatigue)
    expected[Path(stopped.value.results_path).stem] = IDENTIFY_FIGURES[:6]     # no fatigue figures
    expected[_trial("nmpc", REGULATION, root).stem] = ["regulation", "fitness"]
    # two closed-loop steps: the figure both draw is told apart by the step's group
    expected[_trial("fc", TRACKING, root).stem] = ["tracking", "regulation", "fitness-01_tracking",
                                                    "fitness-02_hold"]
    for controller in ("nmpc", "pid"):
        expected[_trial(controller, FATIGUE_COMPARISON, root).stem] = ["regulation", "fitness", "contractions"]
    return root / "results", expected


def _check_png(path, name: str) -> None:
    image = imread(path)
    assert image.shape[:2] == (round(HEIGHTS_IN[name] * DPI), round(WIDTH_IN * DPI)), (path.name, image.shape)
    rgb = np.round(image[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
    ink = np.any(rgb < 235, axis=1).mean()
    assert 0.01 < ink < 0.6, f"{path.name}: {ink:.1%} of the pixels are not background"
    colours = {tuple(c) for c in rgb[::7]}
    assert len(colours) > 20, f"{path.name}: only {len(colours)} distinct colours"
    coloured = (rgb.max(axis=1).astype(int) - rgb.min(axis=1)) > 60       # a curve, not only black text
    assert coloured.sum() > 200, f"{path.name}: no coloured curve"


def _check_pdf(path) -> None:
    assert path.read_bytes()[:4] == b"%PDF", path.name


def test_subject_figures_draws_every_figure_of_every_session(sessions):
    results, expected = sessions
    with warnings.catch_warnings():
        warnings.simplefilter("error", FigureWarning)       # no figure may fail quietly
        written = subject_figures(results, "P1") + subject_figures(results, "P1-stopped")
    out = results / "P1" / "figures"
    protocol = "fatigue-comparison-short"
    want = {f"{stem}_{name}" for stem, names in expected.items() for name in names}
    want |= {f"P1_{protocol}_fitness-comparison", f"P1_{protocol}_contractions-comparison"}
    got = {p.stem for p in written}
    assert got == want
    assert all(p.with_suffix(".pdf") in written and p.with_suffix(".png") in written for p in written)
    for path in written:
        assert path.is_file() and path.stat().st_size > 5000, path
        if path.suffix == ".pdf":
            _check_pdf(path)
        else:
            _check_png(path, re.sub(r"-\d\d_.*$", "", path.stem.split("_", 2)[2]))
    assert {p.parent for p in written} == {out, results / "P1-stopped" / "figures"}


def test_a_stopped_identification_is_drawn_from_what_it_holds(sessions, tmp_path):
    results, _ = sessions
    path = next((results / "P1-stopped").glob("*.h5"))
    session = open_session(path)
    assert session.attrs["status"] == "aborted" and "identified_subject" not in session.attrs
    assert "fatigue" not in session.fits and session.steps["06_fatigue"].attrs["status"] == "aborted"
    written = session_figures(path, tmp_path)
    assert sorted(p.name for p in written) == sorted(f"{path.stem}_{name}{ext}" for name in IDENTIFY_FIGURES[:6]
                                                    for ext in (".png", ".pdf"))


def test_session_figures_writes_where_asked(sessions, tmp_path):
    results, expected = sessions
    stem = next(s for s, names in expected.items() if "contractions" in names)
    written = session_figures(results / "P1" / f"{stem}.h5", tmp_path / "out")
    names = ("regulation", "fitness", "contractions")
    assert sorted(p.name for p in written) == sorted(f"{stem}_{n}{ext}" for n in names for ext in (".png", ".pdf"))
    assert all(p.parent == tmp_path / "out" for p in written)


def _boxes(fig):
    """Return the boxes that must not overlap (titles, axis labels, legends), and those plus each axes' drawn box."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    labels = [fig._suptitle] + [t for ax in fig.axes for t in (ax.title, ax._left_title, ax._right_title,
                                                               ax.xaxis.label, ax.yaxis.label)]
    labels = [t for t in labels if t is not None and t.get_visible() and t.get_text()]
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]
    blocks = [(t.get_text().splitlines()[0], t.get_window_extent(renderer)) for t in labels]
    blocks += [(f"legend {k}", legend.get_window_extent(renderer)) for k, legend in enumerate(legends)]
    # an axes' tight box holds what it draws: tick labels, axis labels, titles, its legend
    drawn = blocks + [(f"axes {k} with its tick labels", ax.get_tightbbox(renderer)) for k, ax in enumerate(fig.axes)]
    return blocks, drawn


def _all_figures(results):
    """Yield (label, figure) for every figure of the test's sessions and the comparisons."""
    compared = []
    for folder in ("P1", "P1-stopped"):
        for path in sorted((results / folder).glob("*.h5")):
            session = open_session(path)
            yield from ((f"{path.stem} {name}", fig) for name, fig in draw_session_figures(session).items())
            if session.attrs.get("protocol_name") == "fatigue-comparison-short":
                compared.append(session)
    yield "fitness comparison", fitness_comparison_figure(compared)
    yield "contractions comparison", contractions_comparison_figure(compared)


def test_no_text_is_clipped_or_overlaps(sessions):
    """Titles, axis labels, legends and tick labels lie inside the canvas; titles, labels and legends don't overlap."""
    results, _ = sessions
    for label, fig in _all_figures(results):
        blocks, everything = _boxes(fig)
        width, height = fig.canvas.get_width_height()
        for text, box in everything:
            assert box.x0 >= -1 and box.y0 >= -1 and box.x1 <= width + 1 and box.y1 <= height + 1, \
                f"{label}: {text!r} is cut off at the canvas's edge"
        for i, (a, box_a) in enumerate(blocks):
            for b, box_b in blocks[i + 1:]:
                overlap = box_a.intersection(box_a, box_b)
                assert overlap is None or overlap.width * overlap.height < 4, f"{label}: {a!r} overlaps {b!r}"
