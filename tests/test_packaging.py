"""Packaging as a new user meets it.

* The README's sourced-workspace command starts the node in a clean shell (``env -i``).
* Each ``package.xml`` lists every runtime dependency its code imports, directly or through the
  repository's own ``synchro_sim`` / ``synchro_msgs_py``.
* ``colcon test`` runs each package's own tests (more than none, none failing).
* ``scripts/setup.sh`` prints one line per step; a failing step prints its whole log.
"""
from __future__ import annotations

import ast
import os
import re
import shutil
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from rosutil import SIM_NODE_NAME, Domain, RosClient

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "ros_ws" / "src"
PACKAGES = ("synchro_sim_node", "synchro_controller", "synchro_bag")
COLCON = Path(sys.executable).with_name("colcon")
REPO_PY = ("synchro_sim", "synchro_msgs_py")  # the repository's own Python packages (pip install -e .)

# import name -> package.xml key, for what is not a ROS package of the same name
KEYS = {"numpy": "python3-numpy", "yaml": "python3-yaml", "matplotlib": "python3-matplotlib",
        "numba": "python3-numba", "tqdm": "python3-tqdm", "jsonschema": "python3-jsonschema",
        "scipy": "python3-scipy", "mcap": "python3-mcap", "mcap_ros2": "python3-mcap-ros2-support",
        "rosbags": "python3-rosbags", "foxglove": "python3-foxglove-sdk",
        "dask": "python3-dask", "SALib": "python3-salib", "pyarrow": "python3-pyarrow", "pymoo": "python3-pymoo",
        "distributed": "python3-distributed"}
ROS = {"rclpy", "std_msgs", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs", "std_srvs", "rcl_interfaces",
       "builtin_interfaces", "synchro_bag",  # synchro_bag: the workspace's own (the recorder)
       "synchro_sim_node"}  # the workspace's own: the controller forks its nodes from their main


# ---------------------------------------------------------------------------------------------- imports
def _optional(tree: ast.AST) -> set[int]:
    """ids of import nodes inside ``try: ... except ImportError`` (optional: the code runs without them)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try):
            names = set()
            for h in node.handlers:
                t = h.type
                for e in (t.elts if isinstance(t, ast.Tuple) else [t]):
                    if isinstance(e, ast.Name):
                        names.add(e.id)
            if names & {"ImportError", "ModuleNotFoundError"}:
                out |= {id(n) for b in node.body for n in ast.walk(b) if isinstance(n, (ast.Import, ast.ImportFrom))}
    return out


def imports_of(pkg_dir: Path) -> set[str]:
    """Top-level names of the non-standard-library modules the package's code imports (anywhere)."""
    out = set()
    for f in pkg_dir.rglob("*.py"):
        tree = ast.parse(f.read_text(encoding="utf-8"))
        skip = _optional(tree)
        for n in ast.walk(tree):
            if id(n) in skip:
                continue
            if isinstance(n, ast.Import):
                out |= {a.name.split(".")[0] for a in n.names}
            elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                out.add(n.module.split(".")[0])
    return {m for m in out if m not in sys.stdlib_module_names and m != pkg_dir.name}


def needed(pkg: str) -> set[str]:
    """package.xml keys the package needs: its imports and those of the repository packages it uses."""
    todo, seen = [SRC / pkg / pkg], set()
    mods: set[str] = set()
    while todo:
        d = todo.pop()
        if d in seen:
            continue
        seen.add(d)
        found = imports_of(d)
        mods |= found
        todo += [ROOT / m for m in found if m in REPO_PY]
    unknown = sorted(m for m in mods if m not in KEYS and m not in ROS and m not in REPO_PY)
    assert not unknown, f"{pkg}: imports {unknown}; add their package.xml keys to KEYS"
    return {KEYS.get(m, m) for m in mods}


def exec_depends(pkg: str) -> set[str]:
    root = ET.parse(SRC / pkg / "package.xml").getroot()
    return {e.text.strip() for tag in ("exec_depend", "depend") for e in root.iter(tag)}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_xml_lists_what_the_code_imports(pkg):
    want = needed(pkg)
    assert {"synchro_sim", "synchro_msgs_py", "python3-numba", "python3-mcap"} <= want  # what the issue names
    missing = want - exec_depends(pkg)
    assert not missing, f"{pkg}/package.xml lacks exec_depend {sorted(missing)}"


def test_import_scan_sees_optional_and_lazy_imports(tmp_path):
    d = tmp_path / "pkg"
    d.mkdir()
    (d / "a.py").write_text("import os\ntry:\n    import lz4\nexcept ImportError:\n    lz4 = None\n"
                            "def f():\n    from mcap.reader import make_reader\n")
    assert imports_of(d) == {"mcap"}


# ---------------------------------------------------------------------------------------------- colcon
@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A copy of the repository's layout (links to .venv and ros_ws/src) where the README's commands run."""
    if not COLCON.exists():
        pytest.fail(f"colcon is not installed next to {sys.executable} (scripts/setup.sh installs it)")
    base = tmp_path_factory.mktemp("readme")
    (base / "ros_ws").mkdir()
    (base / "ros_ws" / "src").symlink_to(SRC)
    (base / ".venv").symlink_to(Path(sys.executable).parents[1])
    yield base
    shutil.rmtree(base, ignore_errors=True)


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text[text.index("**Building with colcon.**"):]
    block = block[block.index("```bash") + len("```bash"):block.index("```", block.index("```bash") + 7)]
    return [ln.strip() for ln in block.strip().splitlines() if ln.strip()]


def _clean_shell(cmd: str, extra: dict | None = None) -> list[str]:
    env = {"HOME": os.environ.get("HOME", "/root"), **(extra or {})}
    return ["env", "-i", *[f"{k}={v}" for k, v in env.items()], "bash", "--noprofile", "--norc", "-c", cmd]


def test_readme_workspace_commands_in_a_clean_shell(workspace):
    cmds = _readme_commands()
    build = next(c for c in cmds if " build " in c)
    run = next(c for c in cmds if c.startswith(". ros_ws/install/setup.sh"))
    test = next(c for c in cmds if " test " in c)
    result = next(c for c in cmds if " test-result " in c)
    out = subprocess.run(_clean_shell(build), cwd=workspace, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    for pkg in PACKAGES:
        assert f"Finished <<< {pkg}" in out.stdout
    # the node, started exactly as the README says, joins the graph
    with Domain() as dom, RosClient(dom, name="readme_probe") as cli:
        env = {"ROS_DOMAIN_ID": str(dom.id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        log = workspace / "node.log"
        with open(log, "w") as fh:
            # its own process group, so that the shell and the node it started stop together
            proc = subprocess.Popen(_clean_shell(run, env), cwd=workspace, stdout=fh,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            cli.spin_until(lambda: SIM_NODE_NAME in _node_names(cli) or proc.poll() is not None, timeout=60,
                           what=f"{SIM_NODE_NAME} started by the README's command")
            assert proc.poll() is None, log.read_text()
        finally:
            _stop_group(proc)
    # colcon test runs every package's own tests
    out = subprocess.run(_clean_shell(test), cwd=workspace, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    out = subprocess.run(_clean_shell(result), cwd=workspace, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    for pkg in PACKAGES:
        m = re.search(rf"{pkg}/pytest\.xml: (\d+) tests?, (\d+) errors?, (\d+) failures?", out.stdout)
        assert m, out.stdout
        assert int(m.group(1)) > 0 and m.group(2) == "0" and m.group(3) == "0", m.group(0)


def _stop_group(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGINT, 10), (signal.SIGKILL, 10)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    # the node may outlive the shell by a moment: wait for the whole group to go
    try:
        os.killpg(proc.pid, 0)
    except ProcessLookupError:
        return
    os.killpg(proc.pid, signal.SIGKILL)


def _node_names(cli) -> set[str]:
    return {(ns.rstrip("/") + "/" + n) for n, ns in cli.node.get_node_names_and_namespaces()}


# ---------------------------------------------------------------------------------------------- set-up
def _fake_repo(tmp_path: Path, requirements: str) -> Path:
    root = tmp_path / "repo"
    (root / "scripts").mkdir(parents=True)
    shutil.copy(ROOT / "scripts" / "setup.sh", root / "scripts" / "setup.sh")
    (root / "requirements.txt").write_text(requirements)
    (root / "requirements.lock").write_text("")
    (root / "pyproject.toml").write_text("[project]\nname = \"x\"\nversion = \"0\"\n")
    return root


def test_setup_failure_prints_the_log_of_the_failing_step(tmp_path):
    # an unparsable requirement: pip fails without touching any index
    root = _fake_repo(tmp_path, "this is not a requirement ==\n")
    env = {**os.environ, "PIP_NO_INDEX": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PYTHON": sys.executable}
    res = subprocess.run(["bash", str(root / "scripts" / "setup.sh")], capture_output=True, text=True, env=env,
                         timeout=300)
    assert res.returncode != 0
    lines = res.stderr.splitlines()
    failed = [i for i, ln in enumerate(lines) if re.match(r"setup: .* \.\.\. FAILED", ln)]
    assert len(failed) == 1, res.stderr
    # before the failure: the banner and one line per step that passed
    assert all(re.match(r"setup: .*( \.\.\. ok \(\d+ s\)|first run takes about a minute\))$", ln)
               for ln in lines[:failed[0]]), res.stderr
    # after it: the step's own output, with pip's error
    assert "ERROR" in "\n".join(lines[failed[0] + 1:]), res.stderr
    assert res.stdout == ""


def test_setup_is_silent_when_up_to_date():
    res = subprocess.run(["bash", str(ROOT / "scripts" / "setup.sh")], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    # up to date: nothing; after a change of its inputs: one line per step
    assert all(re.match(r"setup: ", ln) for ln in res.stderr.splitlines()), res.stderr
    assert "Warning" not in res.stderr and res.stdout == ""
