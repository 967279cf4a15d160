"""synchro-bag report: a self-contained HTML report of a campaign folder that refers to every run."""
from __future__ import annotations

import base64
import re
import subprocess
import sys

import pytest

from synchro_sim import Params, profiles

from synchro_bag import write

MAXES = (300, 400, 500)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags") / "fig5_sweep"
    for i, fmax in enumerate(MAXES):
        spec = f"paper:rate=3000,max={fmax}"
        rec = write.record_lockstep(Params(), profiles.parse_profile(spec), t_end=1.0, profile_spec=spec,
                                    run=f"max_{fmax}")
        rec.manifest["campaign"] = "fig5_sweep"
        write.write_bag(root / f"run_{i:03d}", rec.streams, rec.manifest)
    return root


def _report(campaign, out):
    return subprocess.run([sys.executable, "-m", "synchro_bag", "report", str(campaign), "-o", str(out)],
                          capture_output=True, text=True, timeout=120)


def test_report_refers_to_every_run(campaign, tmp_path):
    out = tmp_path / "report.html"
    res = _report(campaign, out)
    assert res.returncode == 0, res.stderr
    assert str(out) in res.stdout
    text = out.read_text()
    for i, fmax in enumerate(MAXES):
        assert f"max_{fmax}" in text
        assert str(campaign / f"run_{i:03d}") in text
    # the sweep was found from the profiles, and is a column and a figure
    assert "profile.max" in text
    assert "Metrics against profile.max" in text
    # self-contained: images are inline PNGs, nothing is fetched
    imgs = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(imgs) >= len(MAXES) + 2  # every run, the overlay, the sweep
    for b in imgs:
        assert base64.b64decode(b)[:8] == b"\x89PNG\r\n\x1a\n"
    _assert_self_contained(text)


def _assert_self_contained(text: str) -> None:
    """Nothing in the page is fetched: every src/href (any quoting) is a data: URI or a #fragment,
    no <script src>, no <link>, no CSS url() or @import."""
    refs = re.findall(r"""\b(?:src|href)\s*=\s*(?:"([^"]*)"|'([^']*)'|([^\s>]+))""", text, flags=re.I)
    for ref in ("".join(r) for r in refs):
        assert ref.startswith(("data:", "#")), ref
    assert not re.search(r"<script\b[^>]*\bsrc", text, flags=re.I)
    assert not re.search(r"<link\b", text, flags=re.I)
    assert not re.search(r"url\s*\(", text, flags=re.I)
    assert not re.search(r"@import", text, flags=re.I)


@pytest.mark.parametrize("bad", [
    "<a href='https://example.org/x'>x</a>", '<img src="//cdn.example.org/a.png">', "<img src=file:///tmp/a.png>",
    '<script src="app.js"></script>', '<link rel="stylesheet" href="s.css">', "<style>b{background:url(a.png)}</style>",
    "<style>@import 'x.css';</style>",
])
def test_the_self_containment_check_catches(bad):
    with pytest.raises(AssertionError):
        _assert_self_contained(f"<html><body>{bad}</body></html>")
    _assert_self_contained("<a href='#run0'>r</a><img src=\"data:image/png;base64,AAAA\">")


def test_report_lists_unreadable_bags(campaign, tmp_path):
    bad = campaign / "run_bad"
    bad.mkdir()
    (bad / "run_bad_0.mcap").write_bytes(b"broken")
    try:
        out = tmp_path / "r.html"
        res = _report(campaign, out)
        assert res.returncode == 2
        assert "Traceback" not in res.stderr
        assert str(bad / "run_bad_0.mcap") in res.stderr
        text = out.read_text()
        assert "could not be read" in text and "run_bad_0.mcap" in text
        assert all(f"max_{m}" in text for m in MAXES)
    finally:
        (bad / "run_bad_0.mcap").unlink()
        bad.rmdir()


def test_report_of_a_folder_without_bags(tmp_path):
    res = _report(tmp_path, tmp_path / "x.html")
    assert res.returncode == 2
    assert str(tmp_path) in res.stderr and "no bag" in res.stderr
