"""Phase labels of Fig. 3 (synchro-sim run --plot, synchro-bag plot) never overlap.

Checked on the rendered text extents at the resolution the figure is saved
at. The paper's baseline has sub-phases (1c .. 1f) shorter than their labels
are wide, so a single row of labels would overlap: the test first checks that
the case arises, then that the placed labels are apart.
"""
from __future__ import annotations

import itertools

import matplotlib.pyplot as plt
import pytest

from synchro_sim import Params, profiles, simulate
from synchro_sim.plotting import PHASE_LABEL_GID, SAVE_DPI, performance_figure

from synchro_bag import plot, write
from synchro_bag.run import load_run


def _extents(fig, dpi):
    fig.set_dpi(dpi)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    texts = [t for t in fig.findobj(lambda a: getattr(a, "get_gid", lambda: None)() == PHASE_LABEL_GID)]
    return texts, [t.get_window_extent(r) for t in texts]


def _overlaps(boxes):
    return [(i, j) for (i, a), (j, b) in itertools.combinations(enumerate(boxes), 2)
            if a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1]


def _one_row_would_overlap(boxes):
    """Would the labels collide if they all sat in one row (same x, y of the first)?"""
    xs = sorted((b.x0, b.x1) for b in boxes)
    return any(x1 > nx0 for (_x0, x1), (nx0, _nx1) in zip(xs, xs[1:]))


@pytest.fixture(scope="module")
def result():
    return simulate(Params(), profiles.PaperProfile())


def test_offline_fig3_labels_apart(result):
    fig = performance_figure(result, title="paper")
    try:
        texts, boxes = _extents(fig, SAVE_DPI)
        assert {t.get_text() for t in texts} >= {"1a", "2", "3a", "4"}
        assert _one_row_would_overlap(boxes), "the case this test is about did not arise"
        assert _overlaps(boxes) == [], [(texts[i].get_text(), texts[j].get_text()) for i, j in _overlaps(boxes)]
    finally:
        plt.close(fig)


@pytest.mark.parametrize("dpi", [65, 80, 100])
def test_bag_fig3_labels_apart(tmp_path, dpi):
    # a ramp whose sub-phases before 2 follow each other closer than their labels are wide
    spec = "ramp:rate=3000,max=400"
    rec = write.record_lockstep(Params(), profiles.parse_profile(spec), t_end=1.0, profile_spec=spec)
    write.write_bag(tmp_path / "run", rec.streams, rec.manifest)
    fig = plot.diagram(load_run(tmp_path / "run"))
    texts, boxes = _extents(fig, dpi)
    assert len(texts) >= 8
    assert _one_row_would_overlap(boxes)
    assert _overlaps(boxes) == [], [(texts[i].get_text(), texts[j].get_text()) for i, j in _overlaps(boxes)]
