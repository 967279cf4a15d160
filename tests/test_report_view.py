"""The campaign report as a reader sees it: rendered in headless Chromium at 1400 px.

The page must fit the window (a wide table scrolls inside its own box), show
profiles as spec strings (never a Python dict repr), name every section once,
and put units in the summary's headers. Chromium is Debian's ``chromium``
package; without it the rendering tests skip with the reason.
"""
from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from synchro_sim import Params, profiles

from synchro_bag import report, write
import html
from synchro_bag import plot
from synchro_bag.run import load_run

WIDTH = 1400
MUS = (0.12, 0.17)
MAXES = (300.0, 500.0)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium not installed "
                                                             "(Debian: apt-get install chromium)")

# Appended to a copy of the report: measures the laid-out page and writes the figures into the DOM,
# which --dump-dom prints after the scripts ran.
_MEASURE = """<script>
window.addEventListener('load', () => {
  const de = document.documentElement;
  const boxes = [...document.querySelectorAll('table')].map(t => {
    const box = t.closest('.wide');
    return {right: t.getBoundingClientRect().right, boxed: !!box,
            box_client: box ? box.clientWidth : null, box_scroll: box ? box.scrollWidth : null,
            box_right: box ? box.getBoundingClientRect().right : null,
            overflow: box ? getComputedStyle(box).overflowX : null};
  });
  const imgs = [...document.images].map(i => i.getBoundingClientRect().right);
  const heads = [...document.querySelectorAll('h2,h3')].map(h => h.innerText);
  const summary = [...document.querySelectorAll('table')[0].rows[0].cells].map(c => c.innerText);
  const pre = document.createElement('pre');
  pre.id = 'measure';
  pre.textContent = JSON.stringify({inner: window.innerWidth, scroll: de.scrollWidth, tables: boxes,
                                    imgs: imgs, heads: heads, summary: summary, text: document.body.innerText});
  document.body.appendChild(pre);
});
</script>"""


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A 2 x 2 grid as synchro-controller records it: profile dicts, ``parameters.`` sweep keys."""
    root = tmp_path_factory.mktemp("bags") / "grid"
    i = 0
    for mu in MUS:
        for fmax in MAXES:
            spec = f"paper:rate=3000,max={fmax:g}"
            rec = write.record_lockstep(Params(mu_cone=mu), profiles.parse_profile(spec), t_end=1.0,
                                        profile_spec=spec, run=f"paper_{i:03d}")
            rec.manifest.update(campaign="grid", profile={"kind": "paper", "rate": 3000.0, "max": fmax},
                                sweep={"parameters.mu_cone": mu, "profile.max": fmax})
            write.write_bag(root / f"run_{i:03d}", rec.streams, rec.manifest)
            i += 1
    return root


@pytest.fixture(scope="module")
def page(campaign, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report.html"
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "report", str(campaign), "-o", str(out)],
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    return out


def _render(page: Path, width: int, tmp: Path) -> dict:
    probe = tmp / f"probe_{width}.html"
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", _MEASURE + "</body>"), encoding="utf-8")
    res = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                          f"--window-size={width},1200", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120)
    m = re.search(r'<pre id="measure">(.*?)</pre>', res.stdout, flags=re.S)
    assert m, f"no measurement in the dumped DOM: {res.stderr[-2000:]}"

    return json.loads(html.unescape(m.group(1)))


def test_profiles_and_sections_in_the_html(page):
    text = page.read_text(encoding="utf-8")
    # spec strings, not reprs of the manifest's dicts
    assert "{&#x27;kind&#x27;" not in text and "{'kind'" not in text and "&#x27;: " not in text
    for fmax in MAXES:  # the manifest's mapping comes back with its keys sorted
        assert re.search(rf"paper:(rate=3000,max={fmax:g}|max={fmax:g},rate=3000)<", text), fmax
    # the campaign swept "parameters.mu_cone"; the manifest's parameters call it "mu_cone": one section
    heads = re.findall(r"<h2>(.*?)</h2>", text)
    assert len(heads) == len(set(heads)), heads
    assert "Metrics against mu_cone" in heads and "Metrics against profile.max" in heads
    assert not any("parameters." in h for h in heads)


def test_settings_present_in_one_run_are_not_a_sweep():
    class R:
        def __init__(self, profile, params):
            self.manifest = {"profile": profile}
            self.params = params

    runs = [R({"kind": "paper", "max": 400.0}, {"mu_cone": 0.1}),
            R({"kind": "slip_scheduled", "after": 300.0, "max": 400.0}, {"mu_cone": 0.1}),
            R({"kind": "paper", "max": 500.0}, {"mu_cone": 0.1})]
    assert report.swept(runs) == ["profile.max"]
    assert report.profile_text({"profile": {"kind": "ramp", "rate": 3000.0, "max": 600}}) == "ramp:rate=3000,max=600"
    assert report.profile_text({"profile": {"kind": "x"}, "profile_text": "x:a=1"}) == "x:a=1"


@needs_chromium
def test_report_fits_1400px_in_chromium(page, tmp_path):
    m = _render(page, WIDTH, tmp_path)
    assert m["inner"] == WIDTH
    assert m["scroll"] <= WIDTH, f"page is {m['scroll']} px wide in a {WIDTH} px window"
    for t in m["tables"]:
        assert t["boxed"] and t["overflow"] == "auto", t
        assert t["box_right"] <= WIDTH
    assert all(r <= WIDTH for r in m["imgs"])
    # key results first, every metric column with its unit
    cells = [c.replace("\n", " ") for c in m["summary"]]
    assert cells[0] == "run"
    assert cells.index("t_sync s") < cells.index("peak force N") < cells.index("max slip rad/s")
    assert cells[-1] == "profile"
    for _name, head, unit, _fmt in report._SUMMARY:
        if unit:
            assert f"{head} {unit}" in cells, (head, cells)
    # no Python reprs anywhere in the rendered text
    assert not re.search(r"\{'|': |\bdict\(", m["text"])
    assert len(m["heads"]) == len(set(m["heads"])), m["heads"]


@needs_chromium
def test_wide_table_scrolls_in_its_own_box(page, tmp_path):
    m = _render(page, 900, tmp_path)
    assert m["scroll"] <= 900, f"page is {m['scroll']} px wide in a 900 px window"
    summary = m["tables"][0]
    assert summary["box_scroll"] > summary["box_client"], "the summary table should overflow its box at 900 px"


@needs_chromium
def test_screenshot_at_1400px(page, tmp_path):
    shot = tmp_path / "report_1400.png"
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--window-size={WIDTH},2400", f"--screenshot={shot}", page.as_uri()],
                   capture_output=True, text=True, timeout=120)
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", data[16:24])
    assert (w, h) == (WIDTH, 2400)


def test_metric_axes_have_units_and_no_offset_text():

    xs = [0.10, 0.12, 0.14]
    series = {"t_sync": [281.33, 281.33001, 281.33002], "peak_force": [300.0, 400.0, 500.0]}
    fig = plot.metric_figure(xs, series, report.axis_label("mu_cone"), groups=[1.0, 1.0, 2.0],
                             group_label="profile.max", group_unit="N",
                             ylabels={k: f"{report._HEAD[k]} / {report._UNIT[k]}" for k in series})
    fig.canvas.draw()
    axes = fig.axes
    assert [a.get_ylabel() for a in axes] == ["t_sync / s", "peak force / N"]
    assert axes[-1].get_xlabel() == "mu_cone / 1"
    for a in axes:
        assert a.yaxis.get_offset_text().get_text() == "" and a.xaxis.get_offset_text().get_text() == ""
    # the legend names every line
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert labels == ["profile.max = 1 N", "profile.max = 2 N"]
    assert len(axes[0].get_lines()) == len(labels)


def test_overlay_names_every_run_and_line_and_shades_no_phases(campaign):

    runs = [load_run(p) for p in sorted(campaign.iterdir())]
    fig = plot.overlay(runs)
    fig.canvas.draw()
    names = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert names == [r.name for r in runs]
    styles = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes]
    assert styles == [["sleeve", "ring"], ["shift force"], ["sleeve", "ring", "gear"]]
    # every drawn line has a colour of a named run and a style the legend of its panel names
    style_of = {"sleeve": "-", "ring": "--", "gear": "-.", "shift force": "-"}
    for ax, legend in zip(fig.axes, styles):
        assert {ln.get_linestyle() for ln in ax.get_lines()} <= {style_of[s] for s in legend}
    assert not any(ax.patches for ax in fig.axes), "phase bands drawn on an overlay of several runs"
    # one run alone keeps its bands
    assert plot.overlay(runs[:1]).axes[0].patches
