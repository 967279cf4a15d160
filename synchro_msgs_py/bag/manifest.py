"""The run's manifest and outcome records of a bag, decoded in one place.

A bag made by :class:`~synchro_msgs_py.bag.writer.BagWriter` carries a
``synchro_manifest`` Metadata record (how the run was made) and a
``synchro_run_status`` record (how it ended), values JSON-encoded.
:func:`decode_manifest` turns the records a reader already holds into
``(manifest, status)``; :func:`read_manifest` reads them from a file, torn or not.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

from mcap.records import Metadata

from .format import MANIFEST_RECORD, STATUS_RECORD, decode_values
from .scan import Scan, mcap_file_of


def decode_manifest(records: Mapping[str, Mapping[str, str]],
                    custom_data: Mapping[str, Any] | None = None) -> tuple[dict, dict]:
    """(manifest, run status) from a bag's Metadata records; empty dicts when absent.

    Without a status record, the status is taken from ``custom_data``'s
    ``synchro.status`` (metadata.yaml) when there is one.
    """
    man = decode_values(records.get(MANIFEST_RECORD, {}))
    status = decode_values(records.get(STATUS_RECORD, {}))
    if not status and isinstance(custom_data, Mapping) and "synchro.status" in custom_data:
        status = {"status": custom_data["synchro.status"]}
    return man, status


def read_bag_records(mcap_path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """Metadata records of a (complete or torn) bag file by name; the last one wins."""
    out: dict[str, dict[str, str]] = {}
    for rec in Scan(Path(mcap_path)).records():
        if isinstance(rec, Metadata):
            out[rec.name] = dict(rec.metadata)
    return out


def read_manifest(bag: str | os.PathLike) -> dict[str, Any]:
    """The run manifest of a bag directory or .mcap file, read even from a torn file.

    JSON-encoded values are decoded; the outcome record, when present, is under
    ``"run_status"``. ValueError when the file has no manifest record.
    """
    p = Path(bag)
    mcap_path = p if p.suffix == ".mcap" else mcap_file_of(p)
    recs = read_bag_records(mcap_path)
    if MANIFEST_RECORD not in recs:
        raise ValueError(f"{mcap_path}: no {MANIFEST_RECORD!r} metadata record")
    man, status = decode_manifest(recs)
    if STATUS_RECORD in recs:
        man["run_status"] = status
    return man
