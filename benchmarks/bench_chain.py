"""How long a 5-task chain takes headless with each agent, on this machine (the issue's figure: a hulc2 chain
in at most 10 s on 2 cores), and how the time splits between the approach and the policy.

Run: python benchmarks/bench_chain.py [--chains 10] [--seed 500] [--agents hulc2 hulc expert] [--affordance C]
[--policy C]  (defaults: the demo checkpoints; medians over the chains; one worker, one torch thread)

A chain's time is evaluate/benchmark.py's own measure: the reset, every subtask's rollout with the oracle
asked after each step, until the chain ends (so a chain that fails early is short). Steps per second divide
the steps taken (approach and budgeted) by the chain's time.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from hulc2_app.evaluate.benchmark import BenchmarkSpec, run_benchmark  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--chains", type=int, default=10)
    parser.add_argument("--seed", type=int, default=500)
    parser.add_argument("--agents", nargs="+", default=["hulc2", "hulc", "expert"])
    parser.add_argument("--affordance", default="models/demo-affordance")
    parser.add_argument("--policy", default="models/demo-policy")
    args = parser.parse_args()
    print(f"{'agent':8} {'s/chain (median)':>17} {'s/subtask':>10} {'steps/s':>8} {'approach share':>15} {'avg length':>11}")
    for kind in args.agents:
        summary = run_benchmark(BenchmarkSpec(kind, args.affordance, args.policy, args.seed), args.chains)
        chains = summary["results"]
        seconds = np.array([c["seconds"] for c in chains])
        runs = [r for c in chains for r in c["runs"]]
        steps = np.array([sum(r["steps"] + r["approach_steps"] for r in c["runs"]) for c in chains])
        approach = sum(r["approach_steps"] for r in runs) / max(1, sum(r["steps"] + r["approach_steps"] for r in runs))
        per_subtask = np.median([c["seconds"] / len(c["runs"]) for c in chains])
        print(f"{kind:8} {np.median(seconds):17.2f} {per_subtask:10.2f} {np.median(steps / seconds):8.0f} "
              f"{100 * approach:14.0f}% {summary['average_length']:11.2f}")


if __name__ == "__main__":
    main()
