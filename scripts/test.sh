#!/usr/bin/env bash
# Runs the checks and the whole test suite (does the set-up first when it is missing):
# ruff (pyproject.toml's [tool.ruff]) and vulture (dead code; [tool.vulture] and
# scripts/vulture_allowlist.py) must pass before pytest runs.
# pytest exits 5 when it collected no test; that is a failure here.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
echo "test.sh: ruff check" >&2
"$root/.venv/bin/ruff" check --quiet .
echo "test.sh: vulture (dead code)" >&2
"$root/.venv/bin/vulture"
set +e
"$root/.venv/bin/python" -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "test.sh: pytest collected no tests" >&2
  exit 1
fi
exit "$rc"
