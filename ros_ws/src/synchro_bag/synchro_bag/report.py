"""A self-contained HTML report of a campaign folder.

One file that opens in a browser without a server: a summary table of every
run, the overlay of all runs, the metrics against the swept quantity, and the
performance diagram of each run, all images embedded as base64 PNG.

The swept quantity is what differs between the runs' manifests: a model
parameter (``parameters``), a profile setting (``paper:rate=R,max=F`` ->
``profile.rate``, ``profile.max``), or what the manifest's ``sweep`` names.
"""
from __future__ import annotations

import base64
import html
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from synchro_sim import PHASES

from . import metrics, plot
from .batch import expand, is_bag, problem
from .reader import BagError
from .run import Run, load_run

_SUMMARY = (("t_sync", "t_sync / s", ".4f"), ("t_engaged", "t_engaged / s", ".4f"), ("feasible", "feasible", ""),
            ("peak_force", "peak force / N", ".1f"), ("mean_force", "mean force / N", ".1f"),
            ("peak_cone_torque", "peak cone torque / N m", ".2f"), ("friction_work", "cone work / J", ".3f"),
            ("work_per_area", "work per area / J/m^2", ".1f"), ("peak_friction_power", "peak friction power / W", ".0f"),
            ("cone_friction_work_per_area", "cone work / J/m^2 (2 pi r b)", ".0f"),
            ("cone_peak_power_per_area", "cone peak power / W/m^2", ".0f"),
            ("cone_temperature_rise", "ring bulk rise / K", ".2f"),
            ("cone_flash_temperature_max", "contact rise / K", ".1f"),
            ("cone_lining_limits_exceeded", "beyond lining limits", ""),
            ("max_slip", "max slip / rad/s", ".2f"), ("double_bump_peak", "double-bump peak / N", ".1f"))
_VS = ("t_sync", "t_engaged", "peak_force", "friction_work", "work_per_area", "double_bump_peak")


@dataclass
class ReportResult:
    path: Path
    runs: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    sweep: list[str] = field(default_factory=list)


def _img(fig, dpi: int = 70) -> str:
    data = base64.b64encode(plot.png_bytes(fig, dpi=dpi)).decode()
    return f'<img alt="" src="data:image/png;base64,{data}">'


def _fmt(v, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "&ndash;"
    if isinstance(v, bool):
        return "yes" if v else '<b class="bad">no</b>'
    if isinstance(v, list):  # names, e.g. the linings whose limits a run exceeds
        return f'<b class="bad">{html.escape(", ".join(map(str, v)))}</b>' if v else "none"
    try:
        return html.escape(format(v, spec))
    except (TypeError, ValueError):
        return html.escape(str(v))


def _profile_settings(spec) -> dict:
    out = {}
    if isinstance(spec, str) and ":" in spec:
        kind, _, rest = spec.partition(":")
        for part in rest.split(","):
            k, eq, v = part.partition("=")
            if eq:
                try:
                    out[f"profile.{k.strip()}"] = float(v)
                except ValueError:
                    pass
    elif isinstance(spec, dict):
        for k, v in spec.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[f"profile.{k}"] = float(v)
    return out


def variables(run: Run) -> dict[str, float]:
    """Numeric settings of a run that a campaign may sweep."""
    out = {}
    for k, v in run.params.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v)
    man = run.manifest
    out.update(_profile_settings(man.get("profile")))
    out.update(_profile_settings(man.get("profile_spec")))
    sweep = man.get("sweep")
    if isinstance(sweep, dict):
        for k, v in sweep.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[str(k)] = float(v)
    return out


def swept(runs: list[Run], names: list[str] | None = None) -> list[str]:
    """Variables whose value differs between the runs (manifest ``sweep`` names first)."""
    if names:
        return names
    vals = [variables(r) for r in runs]
    keys = sorted({k for v in vals for k in v})
    varying = [k for k in keys if len({v.get(k) for v in vals}) > 1]
    named = []
    for r in runs:
        s = r.manifest.get("sweep")
        if isinstance(s, str):
            named.append(s)
        elif isinstance(s, dict):
            named.extend(map(str, s))
    first = [k for k in dict.fromkeys(named) if k in varying]
    return first + [k for k in varying if k not in first]


_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.85em}td,th{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}.bad{color:#b00}img{max-width:100%}
.run{margin:1em 0;padding:.5em;border:1px solid #ddd}.err{color:#b00}code{font-size:.9em}
"""


def build(campaign_dir: str | Path, output: str | Path, *, sweep: str | None = None) -> ReportResult:
    """Write the report of every bag under ``campaign_dir`` to ``output``.

    Raises
    ------
    BagError
        ``campaign_dir`` does not exist or holds no bag at all.
    """
    root = Path(campaign_dir)
    if not root.exists():
        raise BagError(root, "no such file or directory")
    paths = [p for p in expand([root]) if p.exists() and is_bag(p)]
    if not paths:
        raise BagError(root, "no bag found (no directory with metadata.yaml or .mcap file)")
    res = ReportResult(Path(output))
    runs: list[Run] = []
    mets: list[dict] = []
    for p in paths:
        try:
            r = load_run(p)
            m = metrics.compute(r)
        except Exception as exc:  # noqa: BLE001 - listed in the report, the other runs go on
            res.errors.append(problem(p, exc))
            continue
        runs.append(r)
        mets.append(m)
    res.runs = [r.bag for r in runs]
    res.sweep = swept(runs, [sweep] if sweep else None)
    vars_ = [variables(r) for r in runs]
    title = f"Campaign {root.name}"
    out = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
           f"<style>{_CSS}</style></head><body>",
           f"<h1>{html.escape(title)}</h1>",
           f"<p>{len(runs)} runs from <code>{html.escape(str(root))}</code>; written "
           f"{html.escape(time.strftime('%Y-%m-%d %H:%M:%S'))}. Times are seconds from the first shift-force "
           f"command.</p>"]
    if res.errors:
        out.append("<h2>Bags that could not be read</h2><ul>")
        out += [f"<li class='err'>{html.escape(e)}</li>" for e in res.errors]
        out.append("</ul>")
    # summary
    out.append("<h2>Summary</h2><table><tr><th class='l'>run</th><th class='l'>profile</th>")
    out += [f"<th>{html.escape(k)}</th>" for k in res.sweep]
    out += [f"<th>{html.escape(h)}</th>" for _k, h, _s in _SUMMARY]
    out.append("</tr>")
    for i, (r, m) in enumerate(zip(runs, mets)):
        prof = r.manifest.get("profile", "")
        out.append(f"<tr><td class='l'><a href='#run{i}'>{html.escape(r.name)}</a></td>"
                   f"<td class='l'>{html.escape(str(prof))}</td>")
        out += [f"<td>{_fmt(vars_[i].get(k), 'g')}</td>" for k in res.sweep]
        out += [f"<td>{_fmt(m.get(k), s)}</td>" for k, _h, s in _SUMMARY]
        out.append("</tr>")
    out.append("</table>")
    # phases
    labels = [lab for lab in PHASES if any(lab in m["phases"] for m in mets)]
    out.append("<h2>Phase durations / ms</h2><table><tr><th class='l'>run</th>")
    out += [f"<th>{lab}</th>" for lab in labels]
    out.append("<th class='l'>from</th></tr>")
    for r, m in zip(runs, mets):
        out.append(f"<tr><td class='l'>{html.escape(r.name)}</td>")
        for lab in labels:
            d = m["phases"].get(lab)
            out.append(f"<td>{_fmt(None if d is None else d * 1e3, '.3f')}</td>")
        out.append(f"<td class='l'>{html.escape(m.get('phase_source', ''))}</td></tr>")
    out.append("</table><p>&ndash; : not visited, or shorter than a tick and not re-simulated "
               "(the ticks cannot tell how long it, and the phase before it, lasted).</p>")
    if runs:
        out.append("<h2>Overlay of all runs</h2>")
        out.append(_img(plot.overlay(runs, title=f"{root.name}: {len(runs)} runs"), dpi=80))
    for i, k in enumerate(res.sweep[:3]):
        xs = [v.get(k, math.nan) for v in vars_]
        series = {name: [m.get(name) for m in mets] for name in _VS}
        # a grid sweep: one curve per value of the other swept setting
        other = next((o for o in res.sweep if o != k), None)
        groups = [v.get(other, math.nan) for v in vars_] if other else None
        out.append(f"<h2>Metrics against {html.escape(k)}</h2>")
        out.append(_img(plot.metric_figure(xs, series, k, groups=groups, group_label=other or ""), dpi=70))
    out.append("<h2>Runs</h2>")
    for i, (r, m) in enumerate(zip(runs, mets)):
        out.append(f"<div class='run' id='run{i}'><h3>{html.escape(r.name)}</h3>"
                   f"<p><code>{html.escape(r.bag)}</code> &mdash; mode {html.escape(r.mode or 'unknown')}, "
                   f"profile {html.escape(str(r.manifest.get('profile', '')))}</p>")
        out.append(_img(plot.diagram(r), dpi=65))
        out.append("</div>")
    out.append("</body></html>")
    res.path.parent.mkdir(parents=True, exist_ok=True)
    res.path.write_text("\n".join(out), encoding="utf-8")
    return res
