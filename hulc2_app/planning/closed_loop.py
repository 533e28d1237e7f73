"""Carrying out a plan in closed loop: each subtask judged by the oracle, retried or replanned on failure.

The HULC++ paper runs each generated subtask for a fixed time and trusts the prompt's scene description;
here the scene is read from the simulation before planning and after every subtask. A subtask is tried as a
chain's are (tasks/chains.py default_attempt: the agent rolled out with the catalog wording, the oracle after
every step). Before each subtask its preconditions are checked in the real state: if they do not hold (the
last subtask did something else than planned) the planner is asked again from that state. A failed subtask
is retried while its preconditions still hold, then replanned. When every subtask has succeeded, the end
state is checked against what the instruction asked (Planner.unfinished: a later subtask may have undone an
earlier one), and what is missing is planned again. Everything is bounded (retries per subtask, replans,
subtasks in all) and recorded: each attempt with its verdict, every plan and why it was made.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hulc2_app.planning.api import PlanError, Step, describe
from hulc2_app.planning.plan import Plan, Planner
from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.chains import Attempt
from hulc2_app.tasks.episode import RolloutResult
from hulc2_app.tasks.symbolic import SymbolicState, holds, snapshot, symbolic
from hulc2_app.training.settings import FormField, check_settings, setting


@dataclass(frozen=True)
class LoopConfig:
    """The loop's bounds (settings: the command line's flags come from these fields)."""

    max_retries: int = setting(1, "further tries of a failed subtask before replanning", flag="max-retries",
                               low=0, high=10, form=FormField("retries per subtask", 0, 5, 1))
    max_replans: int = setting(2, "new plans from the scene as it is, after a failure", flag="max-replans",
                               low=0, high=20, form=FormField("replans", 0, 10, 1))
    max_subtasks: int = setting(24, "attempts in all for one instruction, retries included", flag="max-subtasks",
                                low=1, high=200)

    def __post_init__(self) -> None:
        check_settings(self)


@dataclass
class SubtaskRecord:
    """One attempt at one subtask."""

    plan: int  # index into LoopResult.plans
    step: int  # index into that plan's steps
    call: str
    task: str
    instruction: str
    success: bool
    steps: int
    reason: str | None = None
    error: str | None = None
    retry: int = 0  # 0: the first try

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class LoopResult:
    """What the loop did for one instruction."""

    instruction: str
    plans: list[Plan] = field(default_factory=list)
    replans: list[dict] = field(default_factory=list)  # {"after": attempts so far, "why": ...}
    attempts: list[SubtaskRecord] = field(default_factory=list)
    done: bool = False  # every subtask of the last plan succeeded
    stopped: str | None = None  # why it ended otherwise

    @property
    def parsed(self) -> bool:
        """Whether the first plan could be made (parsed and grounded)."""
        return bool(self.plans)

    @property
    def in_row(self) -> int:
        """Subtasks done in a row before the first failed attempt (the paper's measure, open loop)."""
        return next((i for i, a in enumerate(self.attempts) if not a.success), len(self.attempts))

    @property
    def succeeded(self) -> int:
        return sum(a.success for a in self.attempts)

    def to_dict(self) -> dict:
        return {"instruction": self.instruction, "done": self.done, "stopped": self.stopped,
                "plans": [p.to_dict() for p in self.plans], "replans": self.replans,
                "attempts": [a.to_dict() for a in self.attempts], "in_row": self.in_row,
                "subtasks_succeeded": self.succeeded}


def seeded_scene(seed: int) -> layout.SceneLayout:
    """The scene of a seed: a layout drawn as chains draw theirs (sim/layout.py sample_layout)."""
    return layout.sample_layout(np.random.default_rng(seed))


def observe(env: PlayTableEnv) -> SymbolicState:
    """The symbolic state of the scene as it is now."""
    return symbolic(snapshot(env))


def unmet(state: SymbolicState, task_name: str) -> list[str]:
    """The task's preconditions that do not hold, in words."""
    return [describe(f) for f in get_task(task_name).requires if not holds(state, f)]


class PlanExecution:
    """The loop's decisions, a subtask at a time, for whoever steps the agent (run_plan headless, the app's
    sim thread): next(state) says which subtask to run now (None once over), report(run, state) takes its
    verdict. A planner that cannot plan ends it with its message in result.stopped."""

    def __init__(self, planner: Planner, instruction: str, state: SymbolicState, config: LoopConfig | None = None,
                 plan: Plan | None = None) -> None:
        self.planner, self.config = planner, config if config is not None else LoopConfig()
        self.result = LoopResult(instruction)
        self.index, self.retry = 0, 0
        try:
            self.plan: Plan | None = plan if plan is not None else planner.plan(instruction, state)
        except PlanError as exc:
            self.plan, self.result.stopped = None, str(exc)
            return
        self.result.plans.append(self.plan)

    def next(self, state: SymbolicState) -> Step | None:
        """The subtask to try from this state; a new plan first if its preconditions do not hold here."""
        while self.plan is not None and self.result.stopped is None:
            if self.index == len(self.plan.steps):
                try:
                    left = self.planner.unfinished(self.plan, state)
                except PlanError as exc:
                    self.result.stopped = f"every subtask succeeded, but what is left cannot be planned: {exc}"
                    return None
                if not left.steps:
                    self.result.done = True
                    return None
                self._replan(f"every subtask succeeded but {', '.join(c.code for c in left.calls)} is still needed",
                             state, left)
                continue
            if len(self.result.attempts) >= self.config.max_subtasks:
                self.result.stopped = f"stopped after {self.config.max_subtasks} subtasks"
                return None
            step = self.plan.steps[self.index]
            missing = unmet(state, step.task)
            if not missing:
                return step
            self._replan(f"before {step.call} ({step.task}): {'; '.join(missing)}", state)
        return None

    def report(self, run: RolloutResult, state: SymbolicState) -> None:
        """The verdict on the subtask next() gave, and the state after it: go on, retry or replan."""
        assert self.plan is not None and self.index < len(self.plan.steps), "report() follows a next() that gave a step"
        step = self.plan.steps[self.index]
        self.result.attempts.append(SubtaskRecord(len(self.result.plans) - 1, self.index, step.call, step.task,
                                                  step.instruction, run.success, run.steps, run.reason, run.error,
                                                  self.retry))
        if run.success:
            self.index, self.retry = self.index + 1, 0
        elif self.retry < self.config.max_retries and not unmet(state, step.task):
            self.retry += 1
        else:
            self._replan(f"{step.call} ({step.task}) failed: {run.reason}" + (f", {run.error}" if run.error else ""),
                         state)

    def _replan(self, why: str, state: SymbolicState, plan: Plan | None = None) -> None:
        """A new plan (the planner's replan, or the one given), unless the replans are spent."""
        if len(self.result.replans) >= self.config.max_replans:
            self.result.stopped = f"{why}; no replans left"
            return
        self.result.replans.append({"after": len(self.result.attempts), "why": why})
        try:
            self.plan = plan if plan is not None else self.planner.replan(self.plan, self.index, state)
        except PlanError as exc:
            self.result.stopped = f"{why}; replanning failed: {exc}"
            return
        self.result.plans.append(self.plan)
        self.index, self.retry = 0, 0


def run_plan(env: PlayTableEnv, planner: Planner, instruction: str, attempt: Attempt,
             config: LoopConfig | None = None, plan: Plan | None = None) -> LoopResult:
    """Plan the instruction from the scene as it is (or start from a given plan, e.g. one the user edited)
    and carry it out subtask by subtask with attempt(task) (tasks/chains.py default_attempt)."""
    execution = PlanExecution(planner, instruction, observe(env), config, plan)
    while (step := execution.next(observe(env))) is not None:
        execution.report(attempt(get_task(step.task)), observe(env))
    return execution.result
