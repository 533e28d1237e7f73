"""Abstract instructions to plans: what a planner returns and how one is chosen.

A Plan is the skill calls a backend wrote and the catalog subtasks they ground to in the scene's symbolic
state (planning/api.py), each with the catalog wording the low-level agent is given. Two backends:
the built-in offline planner (planning/offline.py, the default, no model download) and any
OpenAI-compatible server (planning/llm.py) prompted as in the HULC++ paper. The closed loop
(planning/closed_loop.py) asks the same planner again from the new state when a subtask fails, and once all
succeeded what is still unfinished; plan_from_text makes a plan of calls a person wrote or edited.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from hulc2_app.planning.api import PlanError, SkillCall, Step, ground
from hulc2_app.planning.parser import parse_plan
from hulc2_app.planning.prompt import state_line
from hulc2_app.tasks.symbolic import SymbolicState


@dataclass
class Plan:
    """A planner's answer for one instruction in one state."""

    instruction: str
    backend: str
    state_line: str  # the scene as the prompt states it
    calls: list[SkillCall]
    steps: list[Step]
    skipped: list[str] = field(default_factory=list)  # calls or goals that already held
    goals: tuple = ()  # the offline planner's goals, which the steps' `goal` indexes (it replans from them)
    completion: str | None = None  # a language model's answer as it came

    def to_dict(self) -> dict:
        out = {"instruction": self.instruction, "backend": self.backend, "state": self.state_line,
               "calls": [c.code for c in self.calls], "steps": [s.to_dict() for s in self.steps],
               "skipped": list(self.skipped)}
        if self.completion is not None:
            out["completion"] = self.completion
        return out


class Planner(Protocol):
    """Writes plans for instructions, grounded in the state it is given."""

    name: str

    def plan(self, instruction: str, state: SymbolicState) -> Plan:
        """The plan for the instruction from this state; PlanError when there is none."""
        ...

    def replan(self, plan: Plan, failed: int, state: SymbolicState) -> Plan:
        """A new plan for what is left once plan.steps[failed] did not work, from the state now."""
        ...

    def unfinished(self, plan: Plan, state: SymbolicState) -> Plan:
        """Once every step succeeded: a plan for what the instruction asked that does not hold now (a later
        subtask undid it, or did it only in the oracle's eyes); no steps when all holds or it cannot tell."""
        ...


def checked_instruction(instruction: str) -> str:
    """The instruction as the planners read it (whitespace normalised); PlanError if it is empty, over
    MAX_INSTRUCTION characters or not text, so that no planner (or model) gets a page of text."""
    from hulc2_app.language import clean_instruction

    try:
        return clean_instruction(instruction)
    except ValueError as exc:
        raise PlanError(f"{exc}; say in a sentence what the robot should do") from None


def plan_from_text(instruction: str, text: str, state: SymbolicState, backend: str = "edited",
                   complete: bool = True) -> Plan:
    """A plan from skill calls written as text (a model's completion, or a plan the user edited): parsed
    against the whitelist, then grounded in the state; PlanParseError or PlanError quote the offending line."""
    calls = parse_plan(text, complete)
    steps, skipped, _ = ground(calls, state)
    return Plan(instruction, backend, state_line(state), calls, steps, skipped,
                completion=text if backend != "edited" else None)
