"""The long-horizon benchmark's commands: `eval` runs agents on seeded chains, `report` puts saved results
side by side."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hulc2_app.agent.kinds import AGENT_KINDS, kinds_help
from hulc2_app.cli.common import AddCommand, UsageError, agent_checkpoints, llm_arguments, llm_config, loop_config, say
from hulc2_app.config import FOLDERS
from hulc2_app.policy.config import MAX_STEPS

MAX_RESULT_BYTES = 200_000_000


def _abstract(args: argparse.Namespace) -> dict:
    """`eval --abstract FILE`: each agent on the abstract instructions, planned and run in closed loop."""
    from tqdm import tqdm

    from hulc2_app.evaluate.abstract import read_cases, run_abstract

    cases = read_cases(args.abstract)
    loop = loop_config(args)
    summaries = []
    for kind in dict.fromkeys(args.agent):
        with tqdm(total=len(cases), desc=f"abstract {kind}", unit="case", file=sys.stderr, disable=args.quiet) as bar:
            summaries.append(run_abstract(cases, kind, *agent_checkpoints(kind, args), args.backend, llm_config(args),
                                          loop, args.max_steps, progress=lambda _: bar.update()))
    if args.json:
        return {"abstract": summaries}
    return {s["agent"]: {k: v for k, v in s.items() if k not in ("results", "agent")}
            | {"per_case": [f"seed {r['seed']} {r['instruction']!r}: {r['in_row']} of {r['planned']} in a row, "
                            f"{r['replans']} replans, end state "
                            f"{'reached' if r['end_state'] else 'missed: ' + '; '.join(r['unmet'])}"
                            + (f" ({r['stopped']})" if r["stopped"] and not r["end_state"] else "")
                            for r in s["results"]]}
            for s in summaries}


def _eval(args: argparse.Namespace) -> dict | None:
    from tqdm import tqdm

    if args.abstract:
        return _abstract(args)

    from hulc2_app.agent.hulc2 import Hulc2Config
    from hulc2_app.evaluate.benchmark import BenchmarkSpec, run_benchmark
    from hulc2_app.evaluate.paraphrases import read_paraphrases
    from hulc2_app.evaluate.report import markdown, write_report

    if args.report and Path(args.report).suffix not in (".html", ".md"):
        raise UsageError(f"--report writes .html or .md, not {args.report}")
    paraphrases = read_paraphrases(args.paraphrases) if args.paraphrases else {}
    summaries = []
    for kind in dict.fromkeys(args.agent):  # each kind once, in the order given, on the same chains
        spec = BenchmarkSpec(kind, *agent_checkpoints(kind, args), args.seed, args.max_steps, paraphrases, args.record,
                             config=Hulc2Config(second_look=not args.no_second_look))
        with tqdm(total=args.chains, desc=f"eval {kind}", unit="chain", file=sys.stderr, disable=args.quiet) as bar:
            summaries.append(run_benchmark(spec, args.chains, args.workers, progress=lambda _: bar.update()))
    files = write_report(summaries, args.report) if args.report else []
    if args.json:
        return {"agents": summaries, "report": [str(f) for f in files]}
    say(markdown(summaries))
    for summary in summaries:
        for chain in summary["results"]:
            failed = next((r for r in chain["runs"] if not r["success"]), None)
            if failed is not None and args.why:
                say(f"{summary['agent']} chain {chain['index']}: {failed.get('task')} failed after "
                    f"{chain['completed']} done: {failed['why']}")
    for f in files:
        say(f"report: {f}")
    return None


def _report(args: argparse.Namespace) -> dict:
    from hulc2_app.evaluate.report import write_report

    summaries = []
    for name in args.results:
        path = Path(name)
        if not path.is_file():
            raise UsageError(f"no results file at {path}")
        if path.stat().st_size > MAX_RESULT_BYTES:
            raise UsageError(f"{path} is larger than any `eval --json` output; name the right file")
        try:
            agents = _agents_in(json.loads(path.read_bytes()))
        except ValueError:
            agents = None
        if agents is None:
            raise UsageError(f"{path} is not the output of `eval --json`")
        summaries += agents
    return {"report": [str(f) for f in write_report(summaries, args.out)]}


def _agents_in(value: object) -> list[dict] | None:
    """The agents' summaries in an `eval --json` output, None if it is not one."""
    agents = value.get("agents") if isinstance(value, dict) else None
    keys = ("agent", "chains", "seed", "max_steps", "paraphrases", "success_at", "average_length", "tasks", "failures")
    if not isinstance(agents, list) or not agents:
        return None
    if not all(isinstance(s, dict) and all(k in s for k in keys) and isinstance(s["success_at"], dict)
               and isinstance(s["tasks"], dict) and isinstance(s["failures"], dict) for s in agents):
        return None
    return agents


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    p = add("eval", "CALVIN's long-horizon benchmark on our table: seeded chains of 5 subtasks, each in a held-out "
                    "wording, judged by the oracle, the chain ending at its first failure", _eval)
    p.add_argument("--agent", nargs="+", choices=tuple(AGENT_KINDS), default=["hulc2"],
                   help=kinds_help() + ". Several run on the same chains")
    p.add_argument("--chains", type=int, default=100)
    p.add_argument("--seed", type=int, default=0, help="chooses the chains' layouts and tasks, and the agents' draws")
    p.add_argument("--models", default=FOLDERS.models, help="where the active checkpoints are")
    p.add_argument("--affordance", help="affordance run (default: the active one in --models)")
    p.add_argument("--policy", help="policy run (default: the active one in --models)")
    p.add_argument("--paraphrases", help="JSON object: task name -> list of instructions, one drawn per subtask "
                                         "(default: each task's held-out paraphrase)")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS, help="steps per subtask after the model-based approach")
    p.add_argument("--workers", type=int, default=1, help="processes, one chain at a time each (same result as 1)")
    p.add_argument("--record", help="folder: each chain written as a recording (opens in the Recordings tab)")
    p.add_argument("--report", help="write the chart and tables to this .html or .md file")
    p.add_argument("--why", action="store_true", help="print each chain's failure and its cause")
    p.add_argument("--no-second-look", action="store_true", help="hulc2, approach: predict once, as the paper "
                                                                 "does (default: again from above the first target)")
    p.add_argument("--abstract", metavar="FILE", help="instead of chains: a JSON list of abstract instructions "
                                                      "(instruction, seed, expected end state), each planned and run in "
                                                      "closed loop: plans that parse, subgoals in a row, end states reached")
    llm_arguments(p)
    p = add("report", "put saved `eval --json` results side by side in one .html or .md report", _report)
    p.add_argument("results", nargs="+", help="files written from `eval --json`")
    p.add_argument("--out", required=True, help="the report: .html or .md")
