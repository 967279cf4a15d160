#!/usr/bin/env bash
# Creates .venv and installs the pinned dependencies and the project's own
# packages (editable), then compiles and caches the numba kernels so that no
# user command pays the first compile. Idempotent: does nothing when the inputs
# are unchanged.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
PY="${PYTHON:-python3}"
venv="$root/.venv"
stamp="$venv/.setup-stamp"

# Every file whose change calls for a reinstall.
inputs=(requirements.txt requirements.lock pyproject.toml)
for f in ros_ws/src/*/setup.py ros_ws/src/*/package.xml; do
  [ -e "$f" ] && inputs+=("$f")
done
want="$(cat "${inputs[@]}" | sha256sum | cut -d' ' -f1)"

# Quiet on success: one line per step. A failing step prints its whole log and stops.
log="$(mktemp "${TMPDIR:-/tmp}/synchro-setup.XXXXXX")"
trap 'rm -f "$log"' EXIT
step() {
  local what="$1"; shift
  local t0=$SECONDS
  if "$@" >"$log" 2>&1; then
    echo "setup: $what ... ok ($((SECONDS - t0)) s)" >&2
  else
    local rc=$?
    echo "setup: $what ... FAILED (exit $rc); its output:" >&2
    cat "$log" >&2
    exit "$rc"
  fi
}

# The kernel cache is valid for one content and modification time of kernel.py and of
# the node's message fill (numba's own key) and one installed set.
kernel_stamp="$venv/.kernel-stamp"
node_fill=ros_ws/src/synchro_sim_node/synchro_sim_node/tick_wire.py
warm_up() {
  local key
  key="$( (cat "$stamp"; cat synchro_sim/kernel.py; stat -c %Y synchro_sim/kernel.py
           cat "$node_fill"; stat -c %Y "$node_fill") | sha256sum | cut -d' ' -f1)"
  if [ -f "$kernel_stamp" ] && [ "$(cat "$kernel_stamp")" = "$key" ]; then
    return 0
  fi
  step "compile and cache the simulation kernels (once, about half a minute)" "$venv/bin/python" -m synchro_sim.warmup
  step "compile and cache the node's message fill (once, a few seconds)" "$venv/bin/python" -m synchro_sim_node.tick_wire
  echo "$key" > "$kernel_stamp"
}

if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  warm_up
  exit 0
fi

echo "setup: installing into $venv (first run takes about a minute)" >&2
if [ ! -x "$venv/bin/python" ]; then
  step "create the virtual environment" "$PY" -m venv "$venv"
fi
step "pip" "$venv/bin/python" -m pip install --upgrade "pip>=24"
step "pinned dependencies (requirements.txt, requirements.lock)" \
  "$venv/bin/python" -m pip install -r requirements.txt -c requirements.lock
editables=(-e .)
for d in ros_ws/src/*/; do
  [ -f "$d/setup.py" ] && editables+=(-e "$d")
done
step "the project's packages (editable)" "$venv/bin/python" -m pip install --no-deps "${editables[@]}"
echo "$want" > "$stamp"
warm_up
echo "setup: done" >&2
