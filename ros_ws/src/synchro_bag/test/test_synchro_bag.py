"""synchro_bag's own tests, run by ``colcon test`` (the repository's tests/ hold the full suite)."""
import json
import xml.etree.ElementTree as ET
from pathlib import Path

from synchro_bag import cli, play

PKG = Path(__file__).resolve().parents[1]


def test_missing_bag_is_bad_input(tmp_path, capsys):
    assert cli.main(["info", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "nothing" in err and len(err.strip().splitlines()) == 1


def test_play_options_parse():
    a = cli.parser().parse_args(["play", "BAG", "--clock", "--start-offset", "0.5", "--remap", "/a:=/b"])
    assert (a.clock, a.start_offset, a.remap) == (play.DEFAULT_CLOCK_HZ, 0.5, ["/a:=/b"])
    assert play.parse_remaps(a.remap) == {"/a": "/b"}


def test_layouts_parse():
    layouts = PKG / "layouts"
    assert "configById" in json.loads((layouts / "synchro_foxglove.json").read_text())
    assert ET.parse(layouts / "synchro_plotjuggler.xml").getroot().tag == "root"
