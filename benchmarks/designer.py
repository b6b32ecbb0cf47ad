"""Designer regeneration time against a bare generate() call, measured in the same run.

    .venv/bin/python benchmarks/designer.py [case.toml ...]

The issue's budget: regeneration without relaxation under 0.5 s for the British Museum case at
l = 2 m. A regeneration is guides from the controls + generate (reusing the flattening) +
measure + in-place updates of both views; the baseline is generate alone with the same
flattening, so the ratio shows the designer's own overhead.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

from gridkit.cases import load_case
from gridkit.generation import generate
from gridkit.widgets import Designer

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = [ROOT / "case_studies" / "british_museum" / "case1_quad.toml"]
REPEATS = 5


def main(paths: list[str]) -> None:
    for path in paths or DEFAULT:
        case = load_case(path)
        start = time.perf_counter()
        designer = Designer(case)
        built = time.perf_counter() - start
        if designer.error:
            print(f"{Path(path).name}: the case does not generate: {designer.error}")
            continue
        guides = designer.guides(designer.guide_smoothing)  # as the designer advanced them
        base, regen = [], []
        for k in range(REPEATS):
            t0 = time.perf_counter()
            generate(designer.trimmed, guides, case.rod_length,
                             pattern=case.pattern, flattening=designer.flattening)
            base.append(time.perf_counter() - t0)
            # alternate a control so every regeneration is a real change
            designer.controls["rotate_1"].value = 0.5 * ((k % 2) + 1)
            regen.append(designer.regeneration_seconds)
            if designer.error:
                print(f"  regeneration failed: {designer.error}")
        b, r = statistics.median(base), statistics.median(regen)
        print(f"{Path(path).name}: {designer.grid.n_nodes} nodes, {designer.grid.n_edges} "
              f"members; designer built in {built:.2f} s (flattening included)")
        print(f"  generate alone {1000 * b:.0f} ms, designer regeneration {1000 * r:.0f} ms "
              f"(ratio {r / b:.2f}); budget 500 ms -> {'within' if r < 0.5 else 'OVER'}")


if __name__ == "__main__":
    main(sys.argv[1:])
