"""The planner on scenes its case file was not written for: each abstract instruction of a case file over
other seeded scenes (seed 500 + 100 k + case index for k = 0..N-1), carried out by the scripted expert.

Run: python benchmarks/abstract_scenes.py [--cases benchmarks/abstract_instructions.json] [--rounds 3]

Prints the share of plans made and of end states reached, and each instruction the planner refused with why
(an instruction can be impossible in a scene: stacking on a block in the cabinet, which no catalog task brings
back to the table).
"""

from __future__ import annotations

import argparse
import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from hulc2_app.evaluate.abstract import read_cases, run_abstract  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", default="benchmarks/abstract_instructions.json")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    cases = read_cases(args.cases)
    reseeded = [dataclasses.replace(case, seed=500 + 100 * k + i)
                for k in range(args.rounds) for i, case in enumerate(cases)]
    result = run_abstract(reseeded, kind="expert")
    print(f"{len(reseeded)} cases on new scenes: plans made {result['plans_parse']:.1%}, end states reached "
          f"{result['end_state_success']:.1%} ({result['wall_s']:.0f} s)")
    for record in result["results"]:
        if not record["end_state"]:
            print(f"  seed {record['seed']} {record['instruction']!r}: {record['stopped'] or record['unmet']}")


if __name__ == "__main__":
    main()
