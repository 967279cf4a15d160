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

# The kernel cache is valid for one content and modification time of kernel.py
# (numba's own key) and one installed set.
kernel_stamp="$venv/.kernel-stamp"
warm_up() {
  local key
  key="$( (cat "$stamp"; cat synchro_sim/kernel.py; stat -c %Y synchro_sim/kernel.py) | sha256sum | cut -d' ' -f1)"
  if [ -f "$kernel_stamp" ] && [ "$(cat "$kernel_stamp")" = "$key" ]; then
    return 0
  fi
  echo "setup: compiling the simulation kernels (once, about half a minute)" >&2
  "$venv/bin/python" -m synchro_sim.warmup
  echo "$key" > "$kernel_stamp"
}

if [ -x "$venv/bin/python" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  warm_up
  exit 0
fi

echo "setup: installing into $venv (first run takes about a minute)" >&2
[ -x "$venv/bin/python" ] || "$PY" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade "pip>=24"
"$venv/bin/python" -m pip install -q -r requirements.txt -c requirements.lock
editables=(-e .)
for d in ros_ws/src/*/; do
  [ -f "$d/setup.py" ] && editables+=(-e "$d")
done
"$venv/bin/python" -m pip install -q --no-deps "${editables[@]}"
echo "$want" > "$stamp"
warm_up
echo "setup: done" >&2
