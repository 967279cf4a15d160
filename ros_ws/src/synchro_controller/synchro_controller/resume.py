"""``--resume``: carry on with a campaign whose output exists, re-running only what is missing.

A run counts as done when ``summary.json`` holds it as ``complete`` and its bag is there
(``metadata.yaml`` written). Every other run is carried out again; a bag folder it left
(failed, interrupted, or never summarised) is moved to
``<output>/logs/<campaign>/<run>/attempt-N/`` first, so nothing is deleted and the bag
folder holds only this campaign's bags.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .campaign import Campaign, RunSpec

__all__ = ["plan_resume"]


def plan_resume(c: Campaign, output: str | Path) -> tuple[list[dict[str, Any]], list[RunSpec]]:
    """(rows kept from the summary, runs to carry out) for ``c`` under ``output``."""
    out_dir = Path(output) / c.name
    summary = out_dir / "summary.json"
    rows: list[dict[str, Any]] = []
    if summary.exists():
        try:
            rows = json.loads(summary.read_text(encoding="utf-8"))["runs"]
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{summary}: cannot resume from it: {exc}") from None
    names = {r.name for r in c.runs}
    kept = [r for r in rows if isinstance(r, dict) and r.get("run") in names and r.get("status") == "complete"
            and (out_dir / r["run"] / "metadata.yaml").exists()]
    kept_names = {r["run"] for r in kept}
    todo = [s for s in c.runs if s.name not in kept_names]
    for s in todo:
        bag = out_dir / s.name
        if bag.exists():
            attempts = Path(output) / "logs" / c.name / s.name
            attempts.mkdir(parents=True, exist_ok=True)
            n = 1
            while (attempts / f"attempt-{n}").exists():
                n += 1
            bag.rename(attempts / f"attempt-{n}")
    return kept, todo
