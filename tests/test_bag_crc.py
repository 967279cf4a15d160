"""Bit flips in every region of a real bag: refused where an MCAP CRC covers the bytes,
and ``synchro-bag recover --force`` still rebuilds the bag.

The regions are found by walking the file's top-level records (opcode, length) with
``struct``, independently of the reader; the summary starts where the footer says.
Where no CRC covers a region (a writer that computed no data-section CRC,
``metadata.yaml``), the test checks that the flip really goes unnoticed, as the
reader's documentation says.
"""
from __future__ import annotations

import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest

from synchro_sim import Params, profiles

from synchro_bag import cli, write
from synchro_bag.run import load_run
from synchro_msgs_py.bag import reader
from synchro_msgs_py.bag.format import MANIFEST_RECORD, MCAP_MAGIC
from synchro_msgs_py.bag.reader import BagError, open_bag

HEADER, FOOTER, SCHEMA, CHANNEL, CHUNK, MESSAGE_INDEX = 0x01, 0x02, 0x03, 0x04, 0x06, 0x07
CHUNK_INDEX, STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = 0x08, 0x0B, 0x0C, 0x0D, 0x0E, 0x0F


def _make(path: Path) -> Path:
    rec = write.record_lockstep(Params(mu_cone=0.12), profiles.parse_profile("ramp:rate=4000,max=400"),
                                t_end=0.3, profile_spec="ramp:rate=4000,max=400", run="crc")
    write.write_bag(path, rec.streams, rec.manifest, chunk_size=16 * 1024)  # several chunks
    return path


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    return _make(tmp_path_factory.mktemp("crc") / "good")


def _mcap(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def _layout(data: bytes) -> tuple[list[tuple[int, int, int]], int]:
    """Top-level records as (opcode, offset, total length), and the summary's start."""
    recs, o = [], len(MCAP_MAGIC)
    while o < len(data) - len(MCAP_MAGIC):
        op, length = struct.unpack_from("<BQ", data, o)
        recs.append((op, o, 9 + length))
        o += 9 + length
    assert o == len(data) - len(MCAP_MAGIC)
    footer = recs[-1]
    assert footer[0] == FOOTER
    (summary_start,) = struct.unpack_from("<Q", data, footer[1] + 9)
    return recs, summary_start


def _flipped(good: Path, tmp_path: Path, name: str, at: int, bit: int = 4) -> Path:
    dst = tmp_path / name
    shutil.copytree(good, dst)
    f = _mcap(dst)
    data = bytearray(f.read_bytes())
    data[at] ^= 1 << bit
    f.write_bytes(bytes(data))
    return dst


def _regions(good: Path) -> list[tuple[str, int]]:
    """(name, byte offset) of the first, a middle and the last byte of one record of each kind."""
    data = _mcap(good).read_bytes()
    recs, summary_start = _layout(data)
    out = [("leading magic", 3), ("trailing magic", len(data) - 3)]
    seen = set()
    for op, off, length in recs:
        section = "summary" if summary_start and off >= summary_start and op != FOOTER else "data"
        key = (section, op)
        if key in seen:
            continue
        seen.add(key)
        for where, at in (("first", off), ("middle", off + length // 2), ("last", off + length - 1)):
            out.append((f"{section} op 0x{op:02x} {where} byte", at))
    return out


def _regions_of_good():
    # the parameters need the layout before the fixture exists: a twin of it (same bytes
    # but for the start time in the manifest), written once at collection
    with tempfile.TemporaryDirectory() as tmp:
        return _regions(_make(Path(tmp) / "good"))


REGIONS = _regions_of_good()


def test_the_bag_has_every_region_and_all_three_crcs(good):
    data = _mcap(good).read_bytes()
    recs, summary_start = _layout(data)
    ops = {op for op, _o, _l in recs}
    assert {HEADER, CHUNK, MESSAGE_INDEX, METADATA, DATA_END, SCHEMA, CHANNEL, CHUNK_INDEX, STATISTICS,
            METADATA_INDEX, SUMMARY_OFFSET, FOOTER} <= ops
    assert summary_start > 0
    data_end = next(o for op, o, _l in recs if op == DATA_END)
    (data_crc,) = struct.unpack_from("<I", data, data_end + 9)
    (summary_crc,) = struct.unpack_from("<I", data, len(data) - 8 - 4)
    chunk = next(o for op, o, _l in recs if op == CHUNK)
    (chunk_crc,) = struct.unpack_from("<I", data, chunk + 9 + 24)
    assert data_crc and summary_crc and chunk_crc
    with open_bag(good) as bag:
        assert all(f.data_verified for f in bag._files)


@pytest.mark.parametrize("name,at", REGIONS, ids=[r[0] for r in REGIONS])
def test_a_flip_anywhere_is_refused(good, tmp_path, name, at):
    bad = _flipped(good, tmp_path, "bad", at)
    with pytest.raises(BagError) as exc:
        with open_bag(bad) as bag:
            load_run(bag)
    assert str(_mcap(bad)) in str(exc.value)


@pytest.mark.parametrize("name,at", [r for r in REGIONS if "0x04" in r[0] or "0x0c" in r[0] or "0x06" in r[0]],
                         ids=[r[0] for r in REGIONS if "0x04" in r[0] or "0x0c" in r[0] or "0x06" in r[0]])
def test_cli_refuses_in_one_line_naming_the_file(good, tmp_path, capsys, name, at):
    """The channel records (summary), the manifest (a metadata record) and a chunk."""
    bad = _flipped(good, tmp_path, "bad", at)
    for cmd in (["analyze", str(bad)], ["info", str(bad)], ["replay", str(bad)]):
        rc = cli.main(cmd)
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert rc == 2, (cmd, err)
        assert len(lines) == 1 and str(_mcap(bad)) in lines[0], (cmd, err)
        assert "CRC" in lines[0] or "corrupt" in lines[0], lines[0]


def _manifest_offset(good: Path) -> int:
    data = _mcap(good).read_bytes()
    recs, _ = _layout(data)
    for op, off, length in recs:
        if op == METADATA and MANIFEST_RECORD.encode() in data[off:off + length]:
            at = data.index(b"\x03\x00\x00\x00crc", off, off + length)  # the run name's value
            return at + 5
    raise AssertionError("no manifest record")


def test_recover_rebuilds_a_bag_with_a_damaged_summary(good, tmp_path, capsys):
    data = _mcap(good).read_bytes()
    recs, summary_start = _layout(data)
    channel = next(o for op, o, _l in recs if op == CHANNEL and o >= summary_start)
    bad = _flipped(good, tmp_path, "bad", channel + 20)
    with pytest.raises(BagError, match="summary section fails its CRC check"):
        open_bag(bad)
    assert cli.main(["recover", "--force", str(bad)]) == 0, capsys.readouterr().err
    with open_bag(good) as ref, open_bag(bad) as fixed:
        assert fixed.message_count == ref.message_count
        a, b = load_run(ref), load_run(fixed)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.force_cmd, b.force_cmd)
    assert b.params == a.params and b.params["mu_cone"] == 0.12


def test_recover_keeps_the_chunks_before_a_damaged_one(good, tmp_path, capsys):
    data = _mcap(good).read_bytes()
    recs, _ = _layout(data)
    chunks = [(o, n) for op, o, n in recs if op == CHUNK]
    assert len(chunks) >= 3
    o, n = chunks[len(chunks) // 2]
    bad = _flipped(good, tmp_path, "bad", o + n // 2)
    with pytest.raises(BagError, match="CRC"):
        open_bag(bad)
    assert cli.main(["recover", "--force", str(bad)]) == 0, capsys.readouterr().err
    with open_bag(good) as ref, open_bag(bad) as fixed:
        assert 0 < fixed.message_count < ref.message_count
        assert fixed.manifest()[0]["run"] == "crc"


def test_without_data_crc_chunks_are_still_checked_but_metadata_records_are_not(good, tmp_path):
    """What the documentation says cannot be checked: a writer that computed no data-section
    CRC (a zero CRC) leaves its metadata records unprotected; chunks keep their own CRC."""
    data = _mcap(good).read_bytes()
    recs, _ = _layout(data)
    data_end = next(o for op, o, _l in recs if op == DATA_END)
    base = tmp_path / "nocrc"
    shutil.copytree(good, base)
    f = _mcap(base)
    raw = bytearray(data)
    raw[data_end + 9:data_end + 13] = b"\0\0\0\0"  # data_section_crc "not available"
    f.write_bytes(bytes(raw))
    with open_bag(base) as bag:
        assert not any(fl.data_verified for fl in bag._files)
        assert bag.manifest()[0]["run"] == "crc"
    # a flip in the manifest goes unnoticed: the changed value is read as it is
    at = _manifest_offset(good)
    unseen = _flipped(base, tmp_path, "unseen", at, bit=0)
    with open_bag(unseen) as bag:
        assert bag.manifest()[0]["run"] != "crc"
    # a flip in a chunk is still refused by the chunk's CRC
    chunk_o, chunk_n = next((o, n) for op, o, n in recs if op == CHUNK)
    hit = _flipped(base, tmp_path, "hit", chunk_o + chunk_n // 2)
    with pytest.raises(BagError, match="corrupt chunk .*CRC mismatch"):
        with open_bag(hit) as bag:
            bag.read()
    # and with the data-section CRC there, the same manifest flip is refused
    with pytest.raises(BagError, match="data section fails its CRC check"):
        open_bag(_flipped(good, tmp_path, "seen", at, bit=0))


def test_verify_data_false_skips_only_the_data_section_crc(good, tmp_path):
    at = _manifest_offset(good)
    bad = _flipped(good, tmp_path, "bad", at, bit=0)
    with open_bag(bad, verify_data=False) as bag:
        assert bag.manifest()[0]["run"] != "crc"
    data = _mcap(good).read_bytes()
    recs, summary_start = _layout(data)
    chunk_o, chunk_n = next((o, n) for op, o, n in recs if op == CHUNK)
    hit = _flipped(good, tmp_path, "hit", chunk_o + chunk_n // 2)
    with pytest.raises(BagError, match="CRC mismatch"):
        with open_bag(hit, verify_data=False) as bag:
            bag.read()
    channel = next(o for op, o, _l in recs if op == CHANNEL and o >= summary_start)
    with pytest.raises(BagError, match="summary section"):
        open_bag(_flipped(good, tmp_path, "summ", channel + 20), verify_data=False)


def test_metadata_yaml_carries_no_checksum(good, tmp_path):
    """Documented: metadata.yaml is outside every CRC; a changed value in it is read as it is."""
    dst = tmp_path / "yaml"
    shutil.copytree(good, dst)
    meta = dst / "metadata.yaml"
    text = meta.read_text()
    assert "ros_distro: jazzy" in text
    meta.write_text(text.replace("ros_distro: jazzy", "ros_distro: jazzz"))
    with open_bag(dst) as bag:
        assert bag.rosbag2["ros_distro"] == "jazzz"
    doc = reader.__doc__
    assert "metadata.yaml" in doc and "What no CRC covers" in doc
    iface = (Path(__file__).resolve().parents[1] / "docs" / "interface.md").read_text()
    assert "data_section_crc" in iface and "metadata.yaml" in iface
