"""How fast hostile YAML inputs are refused, against loading an ordinary file.

    .venv/bin/python benchmarks/bench_inputs.py

Prints, best of 5 each, the wall time of synchro_sim.yamlio.load_yaml on:
- the shipped node params file (the baseline, accepted);
- a billion-laughs params file (9 levels of 9 aliases, about 4e8 leaves once expanded);
- a doubling chain (2 aliases per level, 2**40 leaves), under the alias count limit;
- a file just over the size limit;
and each as a ratio to the baseline. Refusals must stay well under 1 s.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

from synchro_sim.yamlio import MAX_YAML_BYTES, load_yaml

ROOT = Path(__file__).resolve().parents[1]
BASELINE = ROOT / "ros_ws/src/synchro_sim_node/config/synchro_sim_node.yaml"


def _laughs() -> str:
    lines = ["l0: &l0 [" + ", ".join(["lol"] * 9) + "]"]
    lines += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]" for i in range(1, 9)]
    return "\n".join(lines + ["sleeve_mass: [*l8, *l8]"]) + "\n"


def _doubling() -> str:
    return "\n".join(["a0: &a0 [x, x]"] + [f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}]" for i in range(1, 41)]) + "\n"


def _best(path: Path) -> tuple[float, str]:
    best, outcome = float("inf"), "accepted"
    for _ in range(5):
        t0 = time.perf_counter()
        try:
            load_yaml(path)
        except ValueError as exc:
            outcome = "refused: " + str(exc).split(": ", 1)[-1][:50]
        best = min(best, time.perf_counter() - t0)
    return best, outcome


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        cases = {"baseline (node params file)": BASELINE}
        for name, text in (("billion laughs", _laughs()), ("doubling chain", _doubling()),
                           ("over the size limit", "#" + "x" * MAX_YAML_BYTES + "\n")):
            p = Path(d) / (name.replace(" ", "_") + ".yaml")
            p.write_text(text)
            cases[f"{name} ({p.stat().st_size} B)"] = p
        base, _ = _best(BASELINE)
        for name, path in cases.items():
            t, outcome = _best(path)
            print(f"{name:<38} {t * 1e3:8.3f} ms  {t / base:6.2f}x baseline  {outcome}")


if __name__ == "__main__":
    main()
