"""`eval --abstract`: abstract instructions planned, carried out in closed loop and judged by their end state.

A case file is a JSON list of {"instruction", "seed", "expect"}: the seed draws the scene as chains draw
theirs, and "expect" states the end state as symbolic facts:
  "drawer_open": bool, "slider_left": bool, "hand_free": bool, "lights": {colour: bool},
  "location": {block: surface or a list of surfaces (any of them)}, "stacked_on": {top block: block below}.
Each case is planned (planning/plan.py) from the scene as the simulation reports it and run with the agent
(planning/closed_loop.py); the figures are the share of plans that parse, the subgoals done in a row (the
HULC++ paper's measure; also for the long cases alone: 5 subtasks or more), and the share whose end state
holds every expected fact (a case without a plan fails, whatever its scene).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.agent.kinds import agent_factory, agent_kind
from hulc2_app.config import SimConfig
from hulc2_app.evaluate.paraphrases import EvaluationError
from hulc2_app.planning.closed_loop import LoopConfig, observe, run_plan, seeded_scene
from hulc2_app.planning.factory import make_planner
from hulc2_app.planning.prompt import state_line
from hulc2_app.policy.config import MAX_STEPS
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.layout import BLOCKS, LIGHTS, SURFACES
from hulc2_app.tasks.chains import default_attempt
from hulc2_app.tasks.symbolic import SymbolicState

LONG = 5  # subtasks a plan needs to count as long
MAX_CASES = 1000
MAX_FILE_BYTES = 1_000_000
EXPECT_KEYS = ("drawer_open", "slider_left", "hand_free", "lights", "location", "stacked_on")


@dataclass(frozen=True)
class AbstractCase:
    instruction: str
    seed: int
    expect: dict


def read_cases(path: str | Path) -> list[AbstractCase]:
    """A case file; EvaluationError naming the case and the mistake for anything else."""
    path = Path(path)
    if not path.is_file():
        raise EvaluationError(f"no abstract instruction file at {path}")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise EvaluationError(f"{path} is larger than {MAX_FILE_BYTES} bytes; no case file is that long")
    try:
        value = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EvaluationError(f"{path} is not JSON text ({exc})") from None
    if not isinstance(value, list) or not 1 <= len(value) <= MAX_CASES:
        raise EvaluationError(f"{path} must hold a JSON list of 1 to {MAX_CASES} cases")
    return [_case(item, i, path) for i, item in enumerate(value)]


def _case(item: object, index: int, path: Path) -> AbstractCase:
    where = f"{path} case {index}"
    if not isinstance(item, dict) or set(item) - {"instruction", "seed", "expect", "note"}:
        raise EvaluationError(f"{where}: a case is an object with instruction, seed and expect (and a note)")
    instruction, seed, expect = item.get("instruction"), item.get("seed"), item.get("expect")
    if not isinstance(instruction, str) or not instruction.strip():
        raise EvaluationError(f"{where}: the instruction must be a non-empty string")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise EvaluationError(f"{where}: the seed must be a whole number of at least 0")
    if not isinstance(expect, dict) or not expect:
        raise EvaluationError(f"{where}: expect must be an object of facts ({', '.join(EXPECT_KEYS)})")
    for key, fact in expect.items():
        problem = _bad_fact(key, fact)
        if problem:
            raise EvaluationError(f"{where}: expect {key}: {problem}")
    return AbstractCase(instruction, seed, expect)


def _bad_fact(key: str, fact: object) -> str | None:
    if key in ("drawer_open", "slider_left", "hand_free"):
        return None if isinstance(fact, bool) else "must be true or false"
    if not isinstance(fact, dict) or not fact:
        return "must be an object" if key in EXPECT_KEYS else f"unknown fact (known: {', '.join(EXPECT_KEYS)})"
    if key == "lights":
        ok = all(c in LIGHTS and isinstance(v, bool) for c, v in fact.items())
        return None if ok else f"maps lights ({', '.join(LIGHTS)}) to true or false"
    if key == "location":
        ok = all(b in BLOCKS and all(s in SURFACES for s in ([v] if isinstance(v, str) else v))
                 and isinstance(v, str | list) and v for b, v in fact.items())
        return None if ok else f"maps blocks ({', '.join(BLOCKS)}) to a surface ({', '.join(SURFACES)}) or a list"
    ok = all(t in BLOCKS and b in BLOCKS and t != b for t, b in fact.items())
    return None if ok else f"maps a block to the block below it ({', '.join(BLOCKS)})"


def unmet_facts(expect: dict, state: SymbolicState) -> list[str]:
    """The expected facts the state does not have, in words."""
    out = []
    for key, fact in expect.items():
        if key == "drawer_open" and state.drawer_open != fact:
            out.append(f"the drawer is {'closed' if fact else 'open'}")
        elif key == "slider_left" and state.slider_left != fact:
            out.append(f"the sliding door is on the {'right' if fact else 'left'}")
        elif key == "hand_free" and (state.held is None) != fact:
            out.append("the hand holds a block" if fact else "the hand is empty")
        elif key == "lights":
            out += [f"the {c} light is {'off' if on else 'on'}" for c, on in fact.items() if state.lights[c] != on]
        elif key == "location":
            for b, where in fact.items():
                if state.location[b] not in ([where] if isinstance(where, str) else where):
                    out.append(f"the {b} block is at {state.location[b]}, not {where}")
        elif key == "stacked_on":
            out += [f"the {t} block is not on the {b} block" for t, b in fact.items() if state.stacked_on.get(t) != b]
    return out


def run_abstract(cases: list[AbstractCase], kind: str = "expert", affordance: str | None = None,
                 policy: str | None = None, backend: str = "offline", llm=None, loop: LoopConfig | None = None,
                 max_steps: int = MAX_STEPS, progress: Callable[[dict], None] | None = None) -> dict:
    """Plan and run every case with one agent kind (loop: the closed loop's bounds, LoopConfig's defaults
    unless given); the figures and each case's record."""
    loop = loop if loop is not None else LoopConfig()
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise EvaluationError(f"the step budget must be a whole number of at least 1, not {max_steps!r}")
    planner = make_planner(backend, llm)
    make = agent_factory(kind, affordance, policy)  # refuses missing checkpoints before any case runs
    if agent_kind(kind).sees:
        import torch

        torch.set_num_threads(1)  # as the benchmark: results independent of the number of threads
    env = PlayTableEnv(SimConfig(render=agent_kind(kind).sees))
    records = []
    started = time.perf_counter()
    try:
        for index, case in enumerate(cases):
            records.append(_run_case(env, planner, make, case, index, loop, max_steps))
            if progress is not None:
                progress(records[-1])
    finally:
        env.close()
    return summarize(kind, backend, records, time.perf_counter() - started, loop, max_steps)


def _run_case(env: PlayTableEnv, planner, make, case: AbstractCase, index: int, loop: LoopConfig,
              max_steps: int) -> dict:
    started = time.perf_counter()
    env.reset(scene=seeded_scene(case.seed))
    agent = make(env, int(np.random.default_rng([case.seed, index]).integers(2**31)))
    start = state_line(observe(env))
    result = run_plan(env, planner, case.instruction, default_attempt(env, agent, max_steps), loop)
    unmet = unmet_facts(case.expect, observe(env))
    planned = len(result.plans[0].steps) if result.plans else 0
    return {"index": index, "instruction": case.instruction, "seed": case.seed, "start": start,
            "parsed": result.parsed, "planned": planned, "in_row": result.in_row, "done": result.done,
            "end_state": result.parsed and not unmet, "unmet": unmet if result.parsed else ["no plan"],
            "replans": len(result.replans),
            "retries": sum(a.retry > 0 for a in result.attempts), "stopped": result.stopped,
            "loop": result.to_dict(), "seconds": time.perf_counter() - started}


def summarize(kind: str, backend: str, records: list[dict], wall_s: float, loop: LoopConfig, max_steps: int) -> dict:
    """The figures over the case records."""
    long = [r for r in records if r["planned"] >= LONG]

    def mean(values: list[float]) -> float | None:
        return float(np.mean(values)) if values else None

    return {
        "agent": kind, "backend": backend, "cases": len(records), "max_steps": max_steps,
        "max_retries": loop.max_retries, "max_replans": loop.max_replans,
        "plans_parse": mean([r["parsed"] for r in records]),
        "end_state_success": mean([r["end_state"] for r in records]),
        "in_row_average": mean([r["in_row"] for r in records]),
        "planned_average": mean([r["planned"] for r in records]),
        "long": {"cases": len(long), "in_row_average": mean([r["in_row"] for r in long]),
                 "planned_average": mean([r["planned"] for r in long]),
                 "end_state_success": mean([r["end_state"] for r in long])},
        "replans": sum(r["replans"] for r in records), "retries": sum(r["retries"] for r in records),
        "wall_s": wall_s, "results": records,
    }
