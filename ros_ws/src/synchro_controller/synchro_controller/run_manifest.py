"""The manifest of one campaign run: how it was made, written first into its bag."""
from __future__ import annotations

import hashlib
import platform
import sys
from typing import Any, Mapping

from .campaign import Campaign, RunSpec


def run_manifest(c: Campaign, spec: RunSpec, index: int, *, base_params: Mapping[str, float],
                 period_ns: int, dt_max: float, sim_node: str,
                 started_by_controller: bool) -> dict[str, Any]:
    """Campaign, run, profile, parameters (node values with the run's overrides), mode, host.

    Provenance (package versions) is added by the recorder.
    """
    text = c.path.read_text(encoding="utf-8") if c.path else ""
    return {
        "campaign": c.name, "campaign_file": str(c.path or ""),
        "campaign_sha256": hashlib.sha256(text.encode()).hexdigest() if text else "",
        "campaign_text": text, "run": spec.name, "run_index": index,
        "runs_total": len(c.runs), "entry": spec.entry, "repetition": spec.repetition,
        "profile": spec.profile, "profile_text": spec.profile_text,
        "controller": list(spec.controller.command) if spec.controller is not None else None,
        "parameter_overrides": spec.parameters,
        "parameters": {**base_params, **spec.parameters},
        "layout": {**base_params, **spec.parameters}.get("layout", "generic"),
        "sweep": spec.sweep_values,
        "end": {"stop_on": list(spec.end.stop_on), "timeout": spec.end.timeout,
                "wall_timeout": spec.end.wall_timeout},
        "mode": c.mode, "publish_rate": c.publish_rate, "period_ns": period_ns,
        "dt_max": dt_max,
        "simulation_node": sim_node, "simulation_started_by_controller": started_by_controller,
        "host": platform.node(), "command_line": " ".join(sys.argv),
    }
