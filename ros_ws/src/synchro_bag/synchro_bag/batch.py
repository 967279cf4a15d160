"""Many bags at once: finding them, and analysing each one without letting one bad bag stop the rest."""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from synchro_sim.outputs import csv_number, dumps_json

from . import metrics
from synchro_msgs_py.bag.reader import BagError
from .run import load_runs


#: Files a campaign folder holds beside its bags; skipped without error.
CAMPAIGN_FILES = frozenset({"summary.csv", "summary.json"})


def is_bag(path: Path) -> bool:
    """A bare ``.mcap`` file, or a directory that is one bag.

    A directory is one bag when it holds ``metadata.yaml`` (a rosbag2 bag, which may be
    split over several ``.mcap`` files), or else exactly one ``.mcap`` file (a bag whose
    recorder was killed before writing ``metadata.yaml``). Several ``.mcap`` files without
    ``metadata.yaml`` are separate runs: each file is its own bag.
    """
    if path.is_file():
        return path.suffix == ".mcap"
    if not path.is_dir():
        return False
    if (path / "metadata.yaml").exists():
        return True
    return len(list(path.glob("*.mcap"))) == 1


def expand(paths: Iterable[str | Path]) -> list[Path]:
    """Bags named by ``paths``: bags themselves, or folders searched (recursively) for bags.

    A path that does not exist is kept, so that reading it reports the problem.
    A folder without any bag is kept too, for the same reason. A campaign's summary files
    (:data:`CAMPAIGN_FILES`) and hidden entries below a folder (``.simulation_node/``)
    are skipped.
    """
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_file() and p.name in CAMPAIGN_FILES:
            continue  # a campaign's summary beside its bags (``analyze DIR/*``): not a bag
        if not p.exists() or is_bag(p) or p.is_file():
            out.append(p)
            continue
        # hidden entries (a campaign's .sim/ folder: the node's log and pid) are not bags
        found = sorted(d for d in p.rglob("*") if d.is_dir() and not _hidden(d, p) and is_bag(d))
        # a .mcap lying loose (in this folder or below) is a bag of its own, unless a bag
        # directory holds it
        found += sorted(f for f in p.rglob("*.mcap") if not _hidden(f, p) and not is_bag(f.parent))
        out.extend(sorted(found) or [p])
    return out


def _hidden(path: Path, root: Path) -> bool:
    return any(part.startswith(".") for part in path.relative_to(root).parts)


@dataclass
class Outcome:
    """One bag of a batch: its metrics, or the problem that stopped it."""

    path: Path
    metrics: dict | None = None
    error: str | None = None


def problem(path: str | Path, exc: BaseException) -> str:
    """One line for what stopped a bag: a :class:`BagError` as it is, anything else as
    ``"<path>: internal error: <type>: <message>"`` (a bug, or input nobody foresaw)."""
    if isinstance(exc, BagError):
        return str(exc)
    return f"{path}: internal error: {type(exc).__name__}: {exc}"


def analyze(paths: Iterable[str | Path]) -> list[Outcome]:
    """Metrics of every bag; a bag that cannot be analysed gets ``error`` (see :func:`problem`).

    One bag's failure, whatever it is, never stops the others. A bag that holds several
    runs (:func:`synchro_bag.run.load_runs`) gives one outcome per run.
    """
    outs = []
    for p in expand(paths):
        try:
            if p.is_dir() and not is_bag(p):
                raise BagError(p, "no bag found in this directory (no metadata.yaml or .mcap file)")
            # a bag that holds several runs gives one outcome per run (never a mixed metric)
            for run in load_runs(p):
                outs.append(Outcome(p, metrics.compute(run)))
        except Exception as exc:  # noqa: BLE001 - reported per bag, the batch goes on
            outs.append(Outcome(p, error=problem(p, exc)))
    return outs


def write_json(outcomes: list[Outcome], path: str | Path) -> None:
    data = [metrics.json_safe(o.metrics) for o in outcomes if o.metrics is not None]
    Path(path).write_text(dumps_json(data, indent=2) + "\n")  # strict: non-finite -> null


def write_csv(outcomes: list[Outcome], path: str | Path) -> None:
    rows = [metrics.to_row(o.metrics) for o in outcomes if o.metrics is not None]
    fields = list(metrics.to_row({}).keys())
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(v) for k, v in r.items()})


def _cell(v) -> str:
    """A CSV cell: empty for a missing or non-finite number."""
    if isinstance(v, float):
        return csv_number(v)
    return "" if v is None else v


def _fmt(v, spec: str) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    try:
        return format(v, spec)
    except (TypeError, ValueError):
        return str(v)


TABLE = (
    ("run", "run", "s"),
    ("layout", "layout", "s"),
    ("t_sync s", "t_sync", ".4f"),
    ("t_eng s", "t_engaged", ".4f"),
    ("ok", "feasible", ""),
    ("F_max N", "peak_force", ".1f"),
    ("F_mean N", "mean_force", ".1f"),
    ("T_cone N m", "peak_cone_torque", ".2f"),
    ("W_cone J", "friction_work", ".2f"),
    ("W/A kJ/m2", "work_per_area_k", ".2f"),
    ("P_max W", "peak_friction_power", ".0f"),
    ("q_A J/mm2", "cone_work_per_mm2", ".4f"),
    ("p_A W/mm2", "cone_power_per_mm2", ".3f"),
    ("dT_ring K", "cone_temperature_rise", ".2f"),
    ("dT_contact K", "cone_flash_temperature_max", ".1f"),
    ("slip rad/s", "max_slip", ".2f"),
    ("bump2 N", "double_bump_peak", ".1f"),
)


def table(outcomes: list[Outcome]) -> str:
    """Terminal table, one line per bag (problems listed as such)."""
    rows = []
    for o in outcomes:
        if o.metrics is None:
            continue
        m = dict(o.metrics)
        wpa = m.get("work_per_area")
        m["work_per_area_k"] = None if wpa is None else wpa / 1e3
        for key, src in (("cone_work_per_mm2", "cone_friction_work_per_area"),
                         ("cone_power_per_mm2", "cone_peak_power_per_area")):
            m[key] = None if m.get(src) is None else m[src] * 1e-6
        rows.append([_fmt(m.get(k), spec) for _h, k, spec in TABLE])
    head = [h for h, _k, _s in TABLE]
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(head, widths)))]
    for r in rows:
        lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    return "\n".join(lines)
