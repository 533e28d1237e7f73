"""A plan in the Agent tab: an abstract instruction planned on the live scene, shown as editable skill calls,
then carried out in closed loop by the tab's agent, a subtask at a time.

The planner (planning/plan.py: the offline one by default, or an OpenAI-compatible server configured from
the environment) writes the plan; the user may edit its calls, which are parsed against the skill API's
whitelist and grounded in the scene as it is (planning/api.py), never executed. The run is the closed
loop's (planning/closed_loop.py PlanExecution): the oracle's verdict after each subtask, retries, replans. An
edited plan is replanned from its own calls (those from the failed one on, grounded again), not from the
planner's reading of the instruction, since the user's edit is what they asked for.
"""

from __future__ import annotations

import logging
from bisect import bisect_right
from dataclasses import dataclass, replace

from hulc2_app.agent.kinds import AgentFactory
from hulc2_app.planning.api import SkillCall, Step, ground
from hulc2_app.planning.closed_loop import PlanExecution
from hulc2_app.planning.factory import make_planner
from hulc2_app.planning.parser import parse_plan
from hulc2_app.planning.plan import Plan, Planner
from hulc2_app.planning.prompt import state_line
from hulc2_app.tasks.episode import Agent, RolloutResult
from hulc2_app.tasks.symbolic import SymbolicState
from hulc2_app.ui.images import code
from hulc2_app.untrusted import markdown_text

EDITED = "edited"


def plan_text(plan: Plan) -> str:
    """The plan's skill calls, one a line: what the plan box shows and the user edits."""
    return "\n".join(call.code for call in plan.calls)


def backend_text(backend: str) -> str:
    """The backend in words, as markdown; the OpenAI-compatible one with where it is asked (never its key), its
    settings from the environment shown as text."""
    if backend == "offline":
        return "the built-in planner (no model needed)"
    from hulc2_app.planning.llm import LLMConfig

    public = LLMConfig.from_env().public()
    return (f"model {code(public['model'])} at {code(public['base_url'])} "
            f"({markdown_text(public['endpoint'])}, key {markdown_text(public['api_key'])})")


def edited_plan(instruction: str, calls: list[SkillCall], state: SymbolicState) -> Plan:
    """The calls grounded in the state, each step's `goal` the index of the call it serves (so a replan can
    go on from that call); PlanError naming the line that cannot run here."""
    steps, skipped, _ = ground(calls, state)
    ends = [len(ground(calls[:i + 1], state)[0]) for i in range(len(calls))]  # steps up to each call, as ground counts
    steps = [replace(step, goal=bisect_right(ends, j)) for j, step in enumerate(steps)]
    return Plan(instruction, EDITED, state_line(state), list(calls), steps, skipped, goals=tuple(calls))


class EditedPlanner:
    """Replans an edited plan from its own calls: from the failed subtask's call on, grounded again in the
    state now (calls whose effect holds by then are skipped). It cannot tell what the instruction asked
    beyond the calls, so the end state is not checked against it."""

    name = EDITED

    def __init__(self, calls: list[SkillCall]) -> None:
        self.calls = calls

    def plan(self, instruction: str, state: SymbolicState) -> Plan:
        return edited_plan(instruction, self.calls, state)

    def replan(self, plan: Plan, failed: int, state: SymbolicState) -> Plan:
        first = plan.steps[failed].goal if failed < len(plan.steps) else len(plan.goals)
        return edited_plan(plan.instruction, list(plan.goals[first:]), state)

    def unfinished(self, plan: Plan, state: SymbolicState) -> Plan:
        return Plan(plan.instruction, self.name, plan.state_line, [], [])


@dataclass
class Planned:
    """What the Plan button made: the instruction, the backend's planner and its plan."""

    instruction: str
    backend: str
    planner: Planner
    plan: Plan

    @classmethod
    def make(cls, instruction: str, backend: str, state: SymbolicState) -> Planned:
        """Plan the instruction from the state with the backend (PlanError: the planner's message)."""
        planner = make_planner(backend)
        return cls(instruction, backend, planner, planner.plan(instruction, state))

    def _own(self, calls: list[SkillCall]) -> bool:
        """Whether these are the planner's calls, unedited."""
        return [c.code for c in calls] == [c.code for c in self.plan.calls]

    def checked(self, text: str, state: SymbolicState) -> Plan:
        """The plan box's calls grounded in the state now, as they would run; while they are the planner's own,
        what it left out because it holds already is said too. PlanError quoting a bad line."""
        calls = parse_plan(text)
        plan = edited_plan(self.instruction, calls, state)
        return replace(plan, skipped=[*self.plan.skipped, *plan.skipped]) if self._own(calls) else plan

    def execution(self, text: str, state: SymbolicState, config) -> PlanExecution:
        """The closed loop for the plan box's text: the planner's own plan while its calls are unchanged (its
        replans then follow the instruction), else the edited calls grounded in the state now."""
        calls = parse_plan(text)
        if self._own(calls):
            return PlanExecution(self.planner, self.instruction, state, config, plan=self.plan)
        return PlanExecution(EditedPlanner(calls), self.instruction, state, config,
                             plan=edited_plan(self.instruction, calls, state))


@dataclass
class PlanRun:
    """A plan being carried out: its closed loop and the factory of each subtask's agent. The loop's decisions
    are made outside the sim thread (a language model may take seconds to replan)."""

    planned: Planned
    execution: PlanExecution
    make: AgentFactory | None = None

    def after(self, verdict: RolloutResult, state: SymbolicState, env, seed: int) -> tuple[Step, Agent] | None:
        """The loop's decision on a subtask's verdict and the state after it (retry, go on, replan): the next
        subtask and the agent for it, or None once the plan is over (a planner's bug ends it too, with why)."""
        try:
            self.execution.report(verdict, state)
            step = self.execution.next(state)
            return None if step is None else (step, self.make(env, seed))
        except Exception as exc:  # noqa: BLE001 - a planner's bug ends the run, not the app
            logging.getLogger(__name__).exception("the plan could not go on")
            self.execution.result.stopped = f"the plan could not go on: {type(exc).__name__}: {exc}"
            return None

    def ended(self, last, stop_asked: bool) -> None:
        """The run is over: unless the loop ended it, say why (Stop, the gizmo or a reset took the arm)."""
        result = self.execution.result
        if result.stopped is None and not result.done:
            taken = last is not None and last.reason == "stopped"
            result.stopped = ("stopped: Stop was pressed" if stop_asked else
                              "stopped: teleop has the arm again" if taken else "stopped before its end")

    def rows(self, subtasks: list, acting: bool, over: bool) -> list[dict]:
        """A row per attempt (the run's subtasks, one per attempt, with its retry and which plan it came from),
        then the current plan's subtasks still to come."""
        result, execution = self.execution.result, self.execution
        rows = []
        for i, sub in enumerate(subtasks):
            attempt = result.attempts[i] if i < len(result.attempts) else None
            state = "running" if acting and i == len(subtasks) - 1 else "pending"
            if sub.result is not None:
                state = "success" if sub.result.success else sub.result.reason
            rows.append({"call": attempt.call if attempt else _current_call(execution), "task": sub.task,
                         "instruction": sub.instruction, "result": state, "steps": sub.steps,
                         "approach_steps": sub.approach_steps,
                         "retry": attempt.retry if attempt else execution.retry,
                         "plan": attempt.plan if attempt else len(result.plans) - 1})
        if not over and execution.plan is not None:
            for step in execution.plan.steps[execution.index + (1 if acting else 0):]:
                rows.append({"call": step.call, "task": step.task, "instruction": step.instruction,
                             "result": "pending", "steps": 0, "approach_steps": 0, "retry": 0,
                             "plan": len(result.plans) - 1})
        return rows

    def status(self, subtasks: list, acting: bool, over: bool) -> dict:
        """What the tab shows of the plan: its rows, the replans with why, and how it ended."""
        result = self.execution.result
        return {"instruction": self.planned.instruction, "backend": self.planned.backend,
                "edited": self.execution.planner.name == EDITED, "rows": self.rows(subtasks, acting, over),
                "replans": list(result.replans), "done": result.done, "stopped": result.stopped,
                "execution": result.to_dict()}


def _current_call(execution: PlanExecution) -> str:
    plan = execution.plan
    return plan.steps[execution.index].call if plan is not None and execution.index < len(plan.steps) else ""
