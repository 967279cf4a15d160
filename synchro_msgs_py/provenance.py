"""Provenance of a run: versions of the packages it depends on, and the repository commit.

The recorder puts it in each bag's manifest (the bag writer takes it as an argument).
"""
from __future__ import annotations

import subprocess
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Iterable


def package_versions(names: Iterable[str] = ()) -> dict[str, str]:
    """Versions of the packages a run depends on (installed distributions), plus git.

    Always includes python, synchro, ros-jazzy-rclpy, mcap, numpy, scipy and numba when
    installed; ``git`` is the repository commit (with ``+dirty``) when available.
    """
    wanted = ["synchro", "ros-jazzy-rclpy", "ros-jazzy-common-interfaces", "mcap", "numpy",
              "scipy", "numba", "PyYAML", "synchro_controller", "synchro_sim_node"]
    wanted += [n for n in names if n not in wanted]
    out = {"python": sys.version.split()[0]}
    for n in wanted:
        try:
            out[n] = version(n)
        except PackageNotFoundError:
            pass
    commit = _git_commit()
    if commit:
        out["git"] = commit
    return out


def _git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        if rev.returncode != 0:
            return ""
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5)
        return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return ""
