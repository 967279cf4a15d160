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
from synchro_sim.outputs import OutputFiles
from synchro_sim.params import SPEC_BY_NAME

from . import metrics, plot
from .batch import expand, is_bag, problem
from synchro_msgs_py.bag.reader import BagError
from .run import Run, load_runs

# (metric, header, unit, format), the key results first
_SUMMARY = (("t_sync", "t_sync", "s", ".4f"), ("t_engaged", "t_engaged", "s", ".4f"), ("feasible", "feasible", "", ""),
            ("peak_force", "peak force", "N", ".1f"), ("friction_work", "cone work", "J", ".3f"),
            ("mean_force", "mean force", "N", ".1f"), ("peak_cone_torque", "peak cone torque", "N m", ".2f"),
            ("work_per_area", "work per area", "J/m\u00b2", ".1f"),
            ("peak_friction_power", "peak friction power", "W", ".0f"),
            ("cone_friction_work_per_area", "cone work (2 pi r_c b)", "J/m\u00b2", ".0f"),
            ("cone_peak_power_per_area", "cone peak power", "W/m\u00b2", ".0f"),
            ("cone_temperature_rise", "ring bulk rise", "K", ".2f"),
            ("cone_flash_temperature_max", "contact rise", "K", ".1f"),
            ("cone_lining_limits_exceeded", "beyond lining limits", "", ""),
            ("max_slip", "max slip", "rad/s", ".2f"), ("double_bump_peak", "double-bump peak", "N", ".1f"))
_VS = ("t_sync", "t_engaged", "peak_force", "friction_work", "work_per_area", "double_bump_peak")
_UNIT = {k: u for k, _h, u, _f in _SUMMARY}
_HEAD = {k: h for k, h, _u, _f in _SUMMARY}
# units of the profile settings of synchro_sim.profiles and the controller's laws
_PROFILE_UNITS = {"rate": "N/s", "release_rate": "N/s", "recover_rate": "N/s", "max": "N", "min": "N",
                  "force": "N", "release": "N", "bump": "N", "floor": "N", "after": "N", "limit": "N",
                  "slip_ref": "rad/s", "v_ref": "m/s", "kp": "N s/m", "ki": "N/m"}
_PARAM_PREFIX = "parameters."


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


def profile_text(man: dict) -> str:
    """The run's profile as a spec string (``paper:rate=3000,max=400``), never a dict repr."""
    text = man.get("profile_text")
    if isinstance(text, str) and text:
        return text
    return _spec_string(man.get("profile", ""))


def _spec_string(spec) -> str:
    if isinstance(spec, dict):
        d = dict(spec)
        kind = str(d.pop("kind", "?"))
        parts = [f"{k}=({_spec_string(v)})" if isinstance(v, dict) else f"{k}={v:g}"
                 if isinstance(v, float) else f"{k}={v}" for k, v in d.items()]
        return kind + (":" + ",".join(parts) if parts else "")
    return "" if spec is None else str(spec)


def _setting_name(key: str) -> str:
    # a campaign sweeps ``parameters.mu_cone``; the manifest's parameters call it ``mu_cone``
    key = str(key)
    return key[len(_PARAM_PREFIX):] if key.startswith(_PARAM_PREFIX) else key


def unit_of(setting: str) -> str:
    """Unit of a swept setting (a model parameter or a profile setting), "" when not known."""
    if setting.startswith("profile."):
        return _PROFILE_UNITS.get(setting[len("profile."):], "")
    spec = SPEC_BY_NAME.get(setting)
    if spec is None:
        return ""
    return "1" if spec.unit in ("1", "") else spec.unit


def axis_label(setting: str) -> str:
    u = unit_of(setting)
    return f"{setting} / {u}" if u else f"{setting} (unit not recorded)"


def variables(run: Run) -> dict[str, float]:
    """Numeric settings of a run that a campaign may sweep, one name each."""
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
                out[_setting_name(k)] = float(v)
    return out


def swept(runs: list[Run], names: list[str] | None = None) -> list[str]:
    """Variables whose value differs between the runs (manifest ``sweep`` names first)."""
    if names:
        return [_setting_name(n) for n in names]
    vals = [variables(r) for r in runs]
    keys = sorted({k for v in vals for k in v})
    # a setting only some runs have (one closed-loop law's gain) is not a sweep
    varying = [k for k in keys if sum(k in v for v in vals) >= 2 and len({v[k] for v in vals if k in v}) > 1]
    named = []
    for r in runs:
        s = r.manifest.get("sweep")
        if isinstance(s, str):
            named.append(_setting_name(s))
        elif isinstance(s, dict):
            named.extend(_setting_name(k) for k in s)
    first = [k for k in dict.fromkeys(named) if k in varying]
    return first + [k for k in varying if k not in first]


_CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1300px;padding:0 1em;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}
.wide{max-width:100%;overflow-x:auto}
table{border-collapse:collapse;font-size:.85em}td,th{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f3f3f3;vertical-align:bottom}th .u{font-weight:normal;color:#555}
td.l,th.l{text-align:left}td.p{text-align:left;white-space:nowrap;font-family:monospace}.bad{color:#b00}
img{max-width:100%;height:auto}
.run{margin:1em 0;padding:.5em;border:1px solid #ddd}.err{color:#b00}code{font-size:.9em;overflow-wrap:anywhere}
"""


def _th(name: str, unit: str) -> str:
    u = f"<br><span class='u'>{html.escape(unit)}</span>" if unit else ""
    return f"<th>{html.escape(name)}{u}</th>"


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
            got = [(r, metrics.compute(r)) for r in load_runs(p)]  # each run of a bag on its own
        except Exception as exc:  # noqa: BLE001 - listed in the report, the other runs go on
            res.errors.append(problem(p, exc))
            continue
        for r, m in got:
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
    # summary: the run, what was swept, the key results, then the rest and the profile
    out.append("<h2>Summary</h2><div class='wide'><table><tr><th class='l'>run</th><th class='l'>layout</th>")
    out += [_th(k, unit_of(k)) for k in res.sweep]
    out += [_th(h, u) for _k, h, u, _s in _SUMMARY]
    out.append("<th class='l'>profile</th></tr>")
    for i, (r, m) in enumerate(zip(runs, mets)):
        out.append(f"<tr><td class='l'><a href='#run{i}'>{html.escape(r.name)}</a></td>"
                   f"<td class='l'>{html.escape(r.layout)}</td>")
        out += [f"<td>{_fmt(vars_[i].get(k), 'g')}</td>" for k in res.sweep]
        out += [f"<td>{_fmt(m.get(k), s)}</td>" for k, _h, _u, s in _SUMMARY]
        out.append(f"<td class='p'>{html.escape(profile_text(r.manifest))}</td></tr>")
    out.append("</table></div>")
    # phases
    labels = [lab for lab in PHASES if any(lab in m["phases"] for m in mets)]
    out.append("<h2>Phase durations / ms</h2><div class='wide'><table><tr><th class='l'>run</th>")
    out += [f"<th>{lab}</th>" for lab in labels]
    out.append("<th class='l'>from</th></tr>")
    for r, m in zip(runs, mets):
        out.append(f"<tr><td class='l'>{html.escape(r.name)}</td>")
        for lab in labels:
            d = m["phases"].get(lab)
            out.append(f"<td>{_fmt(None if d is None else d * 1e3, '.3f')}</td>")
        out.append(f"<td class='l'>{html.escape(m.get('phase_source', ''))}</td></tr>")
    out.append("</table></div><p>&ndash; : not visited, or shorter than a tick and not re-simulated "
               "(the ticks cannot tell how long it, and the phase before it, lasted).</p>")
    if runs:
        out.append("<h2>Overlay of all runs</h2>")
        if len(runs) > 1:
            out.append("<p>Colours are runs, line styles quantities. No phases are shaded: each run has its own "
                       "(see the runs below).</p>")
        out.append(_img(plot.overlay(runs, title=f"{root.name}: {len(runs)} runs"), dpi=100))
    for k in res.sweep[:3]:
        xs = [v.get(k, math.nan) for v in vars_]
        series = {name: [m.get(name) for m in mets] for name in _VS}
        # a grid sweep: one curve per value of the other swept setting
        other = next((o for o in res.sweep if o != k), None)
        groups = [v.get(other, math.nan) for v in vars_] if other else None
        out.append(f"<h2>Metrics against {html.escape(k)}</h2>")
        ylabels = {name: f"{_HEAD[name]} / {_UNIT[name]}" for name in _VS}
        out.append(_img(plot.metric_figure(xs, series, axis_label(k), groups=groups,
                                           group_label=other or "",
                                           group_unit=unit_of(other) if other else "", ylabels=ylabels), dpi=90))
    out.append("<h2>Runs</h2>")
    for i, r in enumerate(runs):
        out.append(f"<div class='run' id='run{i}'><h3>{html.escape(r.name)}</h3>"
                   f"<p><code>{html.escape(r.bag)}</code> &mdash; mode {html.escape(r.mode or 'unknown')}, "
                   f"layout {html.escape(r.layout)}, "
                   f"profile <code>{html.escape(profile_text(r.manifest))}</code></p>")
        out.append(_img(plot.diagram(r), dpi=80))
        out.append("</div>")
    out.append("</body></html>")
    with OutputFiles() as files:  # atomic: no partial report on a write error
        files.write_text(res.path, "\n".join(out))
    return res
