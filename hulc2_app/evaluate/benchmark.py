"""The long-horizon benchmark (`eval`): CALVIN's protocol on our table, for any agent.

Chains of 5 subtasks from seeded initial layouts (tasks/chains.py), each subtask given in its held-out
paraphrase (or one drawn from a paraphrase file), the oracle asked after every step, 180 steps per subtask
for what the agent does after its model-based approach (those steps are not counted, as in the HULC++
paper); a chain stops at its first failure. Chain i's agent seed and wordings come from (seed, i) and each
chain starts from its own reset, so W worker processes give the same table as one. A failed subtask says
why (evaluate/failures.py). With a recordings folder each chain is written as an agent recording.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from hulc2_app.agent.hulc2 import Hulc2Config
from hulc2_app.agent.kinds import AgentFactory, agent_factory, agent_kind
from hulc2_app.agent.recording import AgentRecording
from hulc2_app.config import SimConfig
from hulc2_app.evaluate.failures import affordance_miss, diagnose, expert_interaction, release_lands
from hulc2_app.evaluate.paraphrases import EvaluationError, check_paraphrases
from hulc2_app.policy.config import MAX_STEPS
from hulc2_app.record.recorder import new_recording_name
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.chains import Chain, run_chain, sample_chains, success_rates
from hulc2_app.tasks.episode import RolloutResult, rollout

MAX_CHAINS = 10_000
MAX_WORKERS = 64


@dataclass(frozen=True)
class BenchmarkSpec:
    """What one benchmark run evaluates: the agent, its checkpoints and the protocol's settings (sent to
    every worker process)."""

    kind: str
    affordance: str | None = None
    policy: str | None = None
    seed: int = 0
    max_steps: int = MAX_STEPS
    paraphrases: Mapping[str, Sequence[str]] = field(default_factory=dict)  # task -> wordings (else held-out)
    record: str | None = None  # folder for one recording per chain
    run_name: str = "eval"  # the recordings' names begin with it (run_benchmark makes it unique)
    config: Hulc2Config = Hulc2Config()

    @property
    def renders(self) -> bool:
        """The scripted expert reads the scene, not the images: without a recording it runs on physics alone."""
        return agent_kind(self.kind).sees or self.record is not None


class _Runner:
    """One process's environment and agent factory, reused for every chain it runs. Its models compute on
    one thread: a sum split over another number of threads rounds differently, and a policy that acts on
    the last bit of a float would make the table depend on the number of workers."""

    def __init__(self, spec: BenchmarkSpec, make: AgentFactory | None = None) -> None:
        import torch

        torch.set_num_threads(1)
        self.spec = spec
        self.make = make if make is not None else agent_factory(spec.kind, spec.affordance, spec.policy, spec.config)
        self.env = PlayTableEnv(SimConfig(render=spec.renders))

    def chain(self, index: int, chain: Chain) -> dict:
        """Run chain `index`; an unexpected failure (a bug) ends that chain with its message, not the run."""
        started = time.perf_counter()
        records: list[dict] = []
        recording = None
        try:
            rng = np.random.default_rng([self.spec.seed, index])
            agent = self.make(self.env, int(rng.integers(2**31)))
            if self.spec.record is not None:
                recording = AgentRecording(self.env, self.spec.record, name=f"{self.spec.run_name}-chain{index:04d}",
                                           seed=self.spec.seed)

            def attempt(task: Task) -> RolloutResult:
                texts = self.spec.paraphrases.get(task.name) or task.eval[:1]
                instruction = texts[int(rng.integers(len(texts)))]
                yardstick = expert_interaction(self.env, task) if agent_kind(self.spec.kind).points else None
                result = rollout(self.env, agent, task, instruction, self.spec.max_steps,
                                 on_step=recording.step if recording else None, approach_images=recording is not None,
                                 on_start=(lambda obs: recording.begin(agent, instruction, task, obs)) if recording else None)
                if recording is not None:
                    recording.end(result)
                info = agent.info()
                prediction = info.get("prediction")
                # a failed release is judged by where it would land (evaluate/failures.py), from its start state
                lands = (release_lands(self.env, task, yardstick, np.asarray(prediction["world"]))
                         if not result.success and prediction and yardstick and yardstick.kind == "release" else None)
                records.append(_record(result, info, yardstick, self.spec.max_steps, lands))
                return result

            completed = run_chain(self.env, chain, attempt=attempt).completed
        except Exception as exc:  # noqa: BLE001 - one broken chain must not lose the others' results
            completed = next((i for i, r in enumerate(records) if not r["success"]), len(records))
            records.append({"task": chain.tasks[len(records)] if len(records) < len(chain.tasks) else None,
                            "success": False, "cause": "error", "why": f"{type(exc).__name__}: {exc}"})
        finally:
            path = recording.close() if recording is not None else None
        return {"index": index, "tasks": chain.tasks, "completed": completed, "runs": records,
                "seconds": time.perf_counter() - started, "recording": str(path) if path else None}

    def close(self) -> None:
        self.env.close()


def _record(result: RolloutResult, info: dict, yardstick, max_steps: int, lands: bool | None) -> dict:
    miss = affordance_miss(info.get("prediction"), yardstick)
    record = {"task": result.task, "instruction": result.instruction, "success": result.success,
              "steps": result.steps, "approach_steps": result.approach_steps, "reason": result.reason,
              "prediction": info.get("prediction"),
              "affordance_miss": None if miss is None else {"px": miss[0], "m": miss[1], "kind": yardstick.kind,
                                                            "release_lands": lands}}
    if not result.success:
        record["cause"], record["why"] = diagnose(result.reason, result.error, max_steps, info, yardstick, lands)
    return record


_RUNNER: _Runner | None = None  # a worker process's own


def _start_worker(spec: BenchmarkSpec) -> None:
    global _RUNNER
    _RUNNER = _Runner(spec)


def _run_in_worker(index: int, chain: Chain) -> dict:
    assert _RUNNER is not None, "the worker was not started"
    return _RUNNER.chain(index, chain)


def run_benchmark(spec: BenchmarkSpec, chains: int = 100, workers: int = 1,
                  progress: Callable[[dict], None] | None = None) -> dict:
    """Run `chains` seeded chains with the spec's agent in `workers` processes; progress(chain record) after
    each. Returns success at 1..5 in a row, the average length, per-task success, the failures by cause,
    every chain's record and the timing. Bad settings or checkpoints raise before any chain runs."""
    if isinstance(chains, bool) or not isinstance(chains, int) or not 1 <= chains <= MAX_CHAINS:
        raise EvaluationError(f"the number of chains must be a whole number from 1 to {MAX_CHAINS}, not {chains!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_WORKERS:
        raise EvaluationError(f"the number of workers must be a whole number from 1 to {MAX_WORKERS}, not {workers!r}")
    if isinstance(spec.max_steps, bool) or not isinstance(spec.max_steps, int) or spec.max_steps < 1:
        raise EvaluationError(f"the step budget must be a whole number of at least 1, not {spec.max_steps!r}")
    if spec.paraphrases:
        spec = replace(spec, paraphrases=check_paraphrases(spec.paraphrases))
    if spec.record is not None:
        Path(spec.record).mkdir(parents=True, exist_ok=True)
        spec = replace(spec, run_name=new_recording_name(f"eval-{spec.kind}"))
    make = agent_factory(spec.kind, spec.affordance, spec.policy, spec.config)  # refuses bad checkpoints now
    sampled = sample_chains(chains, spec.seed)
    started = time.perf_counter()
    results: list[dict] = []
    if workers == 1:
        runner = _Runner(spec, make)
        try:
            for index, chain in enumerate(sampled):
                results.append(runner.chain(index, chain))
                if progress is not None:
                    progress(results[-1])
        finally:
            runner.close()
    else:
        results = _in_workers(spec, sampled, workers, progress)
    results.sort(key=lambda r: r["index"])
    return summarize(spec, results, workers, time.perf_counter() - started)


def _in_workers(spec: BenchmarkSpec, chains: list[Chain], workers: int, progress) -> list[dict]:
    # spawn: each worker makes its own GL context; a worker that dies breaks the pool with an error, not a hang
    pool = ProcessPoolExecutor(min(workers, len(chains)), mp_context=get_context("spawn"), initializer=_start_worker,
                               initargs=(spec,))
    results = []
    try:
        jobs = [pool.submit(_run_in_worker, i, chain) for i, chain in enumerate(chains)]
        for job in as_completed(jobs):
            results.append(job.result())
            if progress is not None:
                progress(results[-1])
    except BrokenProcessPool:
        raise EvaluationError("a worker process died (out of memory, or the renderer crashed); run with fewer "
                              "workers") from None
    finally:
        pool.shutdown(cancel_futures=True)
    return results


def summarize(spec: BenchmarkSpec, results: list[dict], workers: int, wall_s: float) -> dict:
    """The figures a paper reports, from the chain records."""
    rates, average = success_rates([r["completed"] for r in results])
    per_task: dict[str, dict] = {}
    for record in (run for r in results for run in r["runs"] if run.get("task")):
        entry = per_task.setdefault(record["task"], {"attempts": 0, "successes": 0})
        entry["attempts"] += 1
        entry["successes"] += bool(record["success"])
    for entry in per_task.values():
        entry["rate"] = entry["successes"] / entry["attempts"]
    causes = Counter(run["cause"] for r in results for run in r["runs"] if not run["success"])
    seconds = [r["seconds"] for r in results]
    return {
        "agent": spec.kind, "affordance": spec.affordance, "policy": spec.policy, "seed": spec.seed,
        "chains": len(results), "max_steps": spec.max_steps, "workers": workers,
        "second_look": spec.config.second_look if agent_kind(spec.kind).points else None,
        "paraphrases": sorted(spec.paraphrases) if spec.paraphrases else "held-out",
        "success_at": {str(k + 1): rate for k, rate in enumerate(rates)}, "average_length": average,
        "tasks": dict(sorted(per_task.items())), "failures": dict(causes.most_common()),
        "chain_seconds_median": float(np.median(seconds)) if seconds else None, "wall_s": wall_s,
        "results": results,
    }


def label(summary: dict) -> str:
    """A short name for an agent's column: its kind and the checkpoints' folder names."""
    names = [Path(summary[key]).name for key in ("policy", "affordance") if summary.get(key)]
    return f"{summary['agent']} ({', '.join(names)})" if names else summary["agent"]

