"""The skill API a planner writes plans in, and how each call maps onto catalog tasks.

The HULC++ paper (Mees, Borja-Diaz, Burgard 2023) has a language model write one skill call per line
(open_drawer(), close_drawer(), pick_and_place(obj, loc), push_button(color)); our catalog adds the
sliding door, stacking, rotating, pushing and lifting. A call is grounded in the symbolic state: it becomes
the catalog task(s) that do it from there, each with the catalog wording the low-level agent is given.
Every call is one catalog task except pick_and_place and stack (a lift, then the place or stack task: the
catalog has no single task for them). A call whose effect already holds (open_drawer() with the drawer
open) is skipped, so a plan written for a slightly different scene still does the right thing.
"""

from __future__ import annotations

from dataclasses import dataclass

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.layout import BLOCKS, LIGHTS
from hulc2_app.tasks import facts
from hulc2_app.tasks.catalog import Task, get_task
from hulc2_app.tasks.chains import instruction_for
from hulc2_app.tasks.symbolic import SymbolicState, apply_effects, holds, stack_base

STOP = "# done."  # ends a plan in the prompt's examples and in a completion
PLACES = ("drawer", "drawer_top", "slider", "container")  # where a held block can be put (the place tasks)
SIDES = ("left", "right")
OBJECTS = tuple(f"{b}_block" for b in BLOCKS)
# what each parameter accepts; a block may also be named by its colour alone ("red")
VALUES: dict[str, tuple[str, ...]] = {"obj": OBJECTS, "on": OBJECTS, "loc": PLACES, "color": LIGHTS,
                                      "side": SIDES, "direction": SIDES}
API_CALLS: dict[str, tuple[str, ...]] = {  # name -> parameters, in the paper's order first
    "open_drawer": (),
    "close_drawer": (),
    "pick_and_place": ("obj", "loc"),
    "push_button": ("color",),
    "move_slider": ("side",),
    "lift": ("obj",),
    "place": ("loc",),
    "stack": ("obj", "on"),
    "unstack": (),
    "rotate": ("obj", "direction"),
    "push": ("obj", "direction"),
}


class PlanError(Hulc2Error):
    """A plan that cannot be made or carried out as written; the message says which line and why."""


@dataclass(frozen=True)
class SkillCall:
    """One call of the skill API with its arguments (blocks as 'red_block'), and the plan line it came from."""

    name: str
    args: tuple[str, ...] = ()
    line: int = 0  # 1-based line of the completion (0: written by the offline planner)

    @property
    def code(self) -> str:
        return f"{self.name}({', '.join(repr(a) for a in self.args)})"


@dataclass(frozen=True)
class Step:
    """One subtask of a plan: the call it serves, the catalog task and the instruction the agent gets."""

    call: str
    task: str
    instruction: str
    goal: int = 0  # which of the planner's goals it serves (the offline planner replans from there)

    def to_dict(self) -> dict:
        return {"call": self.call, "task": self.task, "instruction": self.instruction}


def block(arg: str) -> str:
    """'red_block' -> 'red' (the layout's name)."""
    return arg.removesuffix("_block")


def where(name: str) -> str:
    """How a place is said in messages."""
    return {"drawer_top": "on top of the drawer", "slider": "in the sliding cabinet", "table": "on the table",
            "container": "in the container", "drawer": "in the drawer"}.get(name, name)


def describe(fact: facts.Precondition) -> str:
    """A precondition in words, for the message when a plan line cannot run."""
    match fact:
        case facts.HandFree():
            return "the hand must be empty"
        case facts.Holding():
            return "the hand must hold a block"
        case facts.DrawerOpen(value):
            return f"the drawer must be {'open' if value else 'closed'}"
        case facts.SliderLeft(value):
            return f"the sliding door must be on the {'left' if value else 'right'}"
        case facts.LightOn(color, on):
            return f"the {color} light must be {'on' if on else 'off'}"
        case facts.At(b, surface):
            return f"the {b} block must be {where(surface)}"
        case facts.Clear(b):
            return f"nothing may be stacked on the {b} block"
        case facts.PushRoom(b, direction):
            return f"the {b} block needs free table to its {'left' if direction > 0 else 'right'}"
        case facts.SurfaceFree(surface):
            return f"there must be room {where(surface)}"
        case facts.StackBase():
            return "another clear block must stand on the table"
        case facts.Stacked():
            return "a block must be stacked on another"
    return repr(fact)


def tasks_for(call: SkillCall, state: SymbolicState) -> list[Task]:
    """The catalog tasks that carry out the call from this state ([] when its effect already holds)."""
    a = call.args
    match call.name:
        case "open_drawer" | "close_drawer":
            opening = call.name == "open_drawer"
            return [] if state.drawer_open == opening else [get_task(call.name)]
        case "move_slider":
            return [] if state.slider_left == (a[0] == "left") else [get_task(f"move_slider_{a[0]}")]
        case "push_button":  # a toggle, as in the paper: which task depends on the light now
            return [get_task(f"turn_{'off' if state.lights[a[0]] else 'on'}_{a[0]}_light")]
        case "lift":
            return [] if state.held == block(a[0]) else [_lift(call, state, block(a[0]))]
        case "place":
            return [get_task(f"place_in_{a[0]}")]
        case "pick_and_place":
            b = block(a[0])
            if state.held != b and state.location[b] == a[1]:
                return []
            return ([] if state.held == b else [_lift(call, state, b)]) + [get_task(f"place_in_{a[1]}")]
        case "stack":
            b, on = block(a[0]), block(a[1])
            if state.stacked_on.get(b) == on:
                return []
            return ([] if state.held == b else [_lift(call, state, b)]) + [get_task("stack_block")]
        case "unstack":
            return [get_task("unstack_block")] if state.stacked_on else []
        case "rotate" | "push":
            return [get_task(f"{call.name}_{block(a[0])}_block_{a[1]}")]
    raise PlanError(f"{call.code} is not a call of the skill API")


def _lift(call: SkillCall, state: SymbolicState, b: str) -> Task:
    surface = state.location[b]
    if surface in ("robot", "block", "air", "lost"):
        why = {"robot": "is in the hand already", "block": "is stacked on another block (unstack it first)",
               "air": "is not resting anywhere", "lost": "fell off the table"}[surface]
        raise PlanError(f"{_at(call)}: the {b} block {why}")
    return get_task(f"lift_{b}_block_{surface}")


def _at(call: SkillCall) -> str:
    return f"line {call.line}, {call.code}" if call.line else call.code


def ground_call(call: SkillCall, state: SymbolicState, goal: int = 0,
                check_room: bool = True) -> tuple[list[Step], SymbolicState]:
    """The call's subtasks from this state and the state they leave; PlanError naming the call when a
    subtask's precondition does not hold (check_room: also the push corridors, known only before blocks move)."""
    steps = []
    for task in tasks_for(call, state):
        for fact in task.requires:
            if isinstance(fact, facts.PushRoom) and not check_room:
                continue
            if not holds(state, fact):
                raise PlanError(f"{_at(call)} cannot run here: {describe(fact)}")
        if task.name == "stack_block" and stack_base(state) != block(call.args[1]):
            raise PlanError(f"{_at(call)}: stacking puts the held block on the first clear block on the table "
                            f"(in the order {', '.join(BLOCKS)}), here the {stack_base(state)} one")
        steps.append(Step(call.code, task.name, instruction_for(task), goal))
        state = apply_effects(state, task.effects)
    return steps, state


def ground(calls: list[SkillCall], state: SymbolicState) -> tuple[list[Step], list[str], SymbolicState]:
    """A plan's calls as subtasks from this state: (steps, the calls skipped because their effect already
    held, the state at the end). Push corridors are checked until the first block moves (after that the
    symbolic state cannot tell; the closed loop checks them in the real scene)."""
    steps: list[Step] = []
    skipped: list[str] = []
    room_known = True
    for call in calls:
        new, state = ground_call(call, state, check_room=room_known)
        if not new:
            skipped.append(call.code)
        steps += new
        room_known = room_known and not any(get_task(s.task).category in ("lift", "stack", "rotate", "push")
                                            for s in new)
    return steps, skipped, state
