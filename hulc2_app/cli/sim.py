"""Commands on the simulated play table: the task catalog, the scripted expert, chains and play."""

from __future__ import annotations

import argparse
import sys

from hulc2_app.cli.common import AddCommand, UsageError, open_env


def _tasks(args: argparse.Namespace) -> dict:
    from hulc2_app.tasks.catalog import CATALOG

    return {"tasks": [t.to_dict() for t in CATALOG], "count": len(CATALOG)}


def _select_tasks(spec: str | None):
    from hulc2_app.tasks.catalog import CATALOG, get_task

    if not spec:
        return CATALOG
    try:
        return tuple(get_task(name.strip()) for name in spec.split(",") if name.strip())
    except KeyError as exc:
        raise UsageError(exc.args[0]) from None


def _expert(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from hulc2_app.tasks.expert import evaluate_expert

    if args.trials < 1:
        raise UsageError("--trials must be at least 1")
    tasks = _select_tasks(args.tasks)
    env = open_env(render=False)
    with tqdm(total=len(tasks) * args.trials, desc="expert", unit="run", file=sys.stderr, disable=args.quiet) as bar:
        results = evaluate_expert(env, args.trials, args.seed, tasks, progress=lambda _: bar.update())
    per_task = {
        name: {"success": sum(r.success for r in runs), "trials": len(runs),
               "rate": sum(r.success for r in runs) / len(runs),
               "failures": sorted({r.reason for r in runs if r.reason}),
               "errors": sorted({r.error for r in runs if r.error})}
        for name, runs in results.items()
    }
    total = sum(v["success"] for v in per_task.values())
    trials = sum(v["trials"] for v in per_task.values())
    return {"seed": args.seed, "trials_per_task": args.trials, "tasks": per_task,
            "overall_rate": total / trials, "successes": total, "runs": trials}


def _chains(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from hulc2_app.tasks.chains import run_chains, sample_chains, success_rates

    if args.count < 1:
        raise UsageError("--count must be at least 1")
    chains = sample_chains(args.count, args.seed)
    out: dict = {"seed": args.seed, "count": len(chains), "chains": [c.tasks for c in chains]}
    if args.run:
        env = open_env(render=False)
        with tqdm(total=len(chains), desc="chains", unit="chain", file=sys.stderr, disable=args.quiet) as bar:
            results = run_chains(env, chains, progress=lambda _: bar.update())
        rates, avg = success_rates(results)
        out.update(success_rate={str(k + 1): r for k, r in enumerate(rates)}, average_length=avg,
                   completed=[r.completed for r in results])
    return out


def _play(args: argparse.Namespace) -> dict:
    from hulc2_app.tasks.play import scripted_play

    if args.steps < 1:
        raise UsageError("--steps must be at least 1")
    env = open_env(render=not args.no_render)
    report = scripted_play(env, args.steps, args.seed)
    out = report.to_dict(env.config.control_hz)
    if not args.events:
        out.pop("events")
    out["rendering"] = not args.no_render
    return out


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    add("tasks", "list the task catalog with its language templates", _tasks)
    p = add("expert", "run each task's scripted expert from seeded valid start states", _expert)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tasks", help="comma-separated task names (default: all)")
    p = add("chains", "sample CALVIN-style 5-task chains; --run executes them with the scripted expert", _chains)
    p.add_argument("--count", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--run", action="store_true")
    p = add("play", "scripted reset-free play, headless", _play)
    p.add_argument("--steps", type=int, default=9000, help="15 Hz control steps (9000 = 10 minutes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-render", action="store_true", help="skip the camera images (physics only)")
    p.add_argument("--events", action="store_true", help="include every task event in the output")
