"""The built-in planner: abstract instructions to skill calls by rules over the symbolic state, no model.

The instruction is read as goals (planning/goals.py); each goal is then grounded in the state as
the plan so far leaves it: what already holds is skipped, preconditions are added (a held block is put away
before the hand is needed, the drawer opened before a block goes in or comes out of it, a stack taken apart
before its lower block is moved, a block in the way moved to a place the instruction does not fill). What it
cannot do here it refuses, saying which part and why. Deterministic: the same instruction and state give the
same plan.

Tidy up: every block that is not stored (on the table, stacked, in the hand) goes to a storage place with
room, the drawer first, then the sliding cabinet's shelf, the container and the top of the drawer; blocks
already stored stay; the drawer ends closed.
"""

from __future__ import annotations

from hulc2_app.planning.api import PLACES, PlanError, SkillCall, Step, ground_call, where
from hulc2_app.planning.goals import Goal, NotUnderstood, understand
from hulc2_app.planning.plan import Plan
from hulc2_app.planning.prompt import state_line
from hulc2_app.sim.layout import BLOCKS, REGIONS
from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.symbolic import SymbolicState, stack_base, stack_top

TIDY_ORDER = ("drawer", "slider", "container", "drawer_top")  # where tidying puts blocks, first with room first
_FREE_ORDER = ("container", "drawer_top", "slider", "drawer")  # where a held block goes when the hand is needed


class _Draft:
    """A plan being written: the calls so far, their subtasks and the state they leave."""

    def __init__(self, state: SymbolicState, wanted: frozenset[str] = frozenset()) -> None:
        self.state = state
        self.calls: list[SkillCall] = []
        self.steps: list[Step] = []
        self.skipped: list[str] = []
        self.room_known = True
        self.goal = 0
        self.wanted = wanted  # the places the instruction puts blocks: a block in the way goes elsewhere first
        self.placed: set[str] = set()  # blocks this instruction put somewhere: never moved again to make room

    def do(self, name: str, *args: str) -> None:
        call = SkillCall(name, tuple(f"{a}_block" if a in BLOCKS and name not in ("push_button",) else a
                                     for a in args))
        steps, self.state = ground_call(call, self.state, self.goal, check_room=self.room_known)
        if steps:
            self.calls.append(call)
            self.steps += steps
            self.room_known = self.room_known and name not in ("lift", "pick_and_place", "stack", "unstack",
                                                               "rotate", "push")

    def room(self, place: str) -> bool:
        return len(self.state.blocks_on(place)) < REGIONS[place].max_blocks

    def free_hand(self, avoid: str | None = None) -> None:
        """Put a held block where there is room (not in `avoid`, not in a closed drawer)."""
        if self.state.held is None:
            return
        for place in _FREE_ORDER:
            if place != avoid and self.room(place) and (place != "drawer" or self.state.drawer_open):
                self.do("place", place)
                return
        raise PlanError(f"the hand holds the {self.state.held} block and there is no room to put it down")

    def drawer(self, opening: bool, asked: bool = False) -> None:
        """Open or close it if it is not so (asked: the instruction said so, and a skip is worth saying)."""
        if asked and self.state.drawer_open == opening:
            self.skipped.append(f"the drawer is {'open' if opening else 'closed'} already")
        if self.state.drawer_open != opening:
            self.free_hand(avoid="drawer")
            self.do("open_drawer" if opening else "close_drawer")

    def liftable(self, b: str) -> None:
        """Make the block one a lift can take: off a stack, nothing on it, its drawer open."""
        s = self.state
        if s.held == b:
            return
        if s.location[b] in ("lost", "air"):
            raise PlanError(f"the {b} block {'fell off the table' if s.location[b] == 'lost' else 'is out of reach'}")
        if s.location[b] == "block" or not s.clear(b):
            top = b if s.location[b] == "block" else next(t for t, under in s.stacked_on.items() if under == b)
            if stack_top(s) != top:
                raise PlanError(f"the {top} block is not the one unstacking takes off")
            self.free_hand()
            self.do("unstack")
        if self.state.location[b] == "drawer":
            self.drawer(True)

    def put(self, b: str, place: str) -> None:
        s = self.state
        if place == "table":
            if s.location[b] == "block":
                self.liftable(b)
            elif s.location[b] != "table":
                raise PlanError(f"no catalog task puts a block down on the table, and the {b} block is "
                                f"{where(s.location[b])}")
            return
        if s.location[b] == place and s.held != b:
            self.skipped.append(f"the {b} block is {where(place)} already")
            return
        if not self.room(place):
            self.make_room(place, b)
        s = self.state
        if place == "drawer" and not s.drawer_open:
            self.free_hand(avoid="drawer")
            self.drawer(True)
        elif s.held not in (None, b):
            self.free_hand(avoid=place)
        self.liftable(b)
        self.do("pick_and_place", b, place)
        self.placed.add(b)

    def make_room(self, place: str, b: str) -> None:
        """Move the blocks in the way of `b` out of `place`, to a place with room that the instruction does not
        fill (as a person would), unless the instruction itself put them there."""
        in_way = [o for o in self.state.blocks_on(place) if o != b and o not in self.placed]
        if not in_way:
            raise PlanError(f"there is no room for the {b} block {where(place)}: it holds the "
                            f"{' and '.join(self.state.blocks_on(place))} block")
        for other in in_way:
            to = next((p for p in sorted(_FREE_ORDER, key=lambda p: p in self.wanted)
                       if p != place and self.room(p)), None)
            if to is None:
                raise PlanError(f"there is no room for the {b} block {where(place)}, and nowhere to move the "
                                f"{other} block it holds")
            self.put(other, to)
            self.placed.discard(other)  # moved out of the way, not asked for: it may move again
            if self.room(place):
                return
        raise PlanError(f"there is no room for the {b} block {where(place)}: it holds the "
                        f"{' and '.join(self.state.blocks_on(place))} block")

    def stack(self, top: str, bottom: str) -> None:
        s = self.state
        if s.stacked_on.get(top) == bottom:
            self.skipped.append(f"the {top} block is on the {bottom} block already")
            return
        if top == bottom:
            raise PlanError(f"the {top} block cannot go on itself")
        if s.location[bottom] not in ("table", "block"):
            raise PlanError(f"stacking needs the {bottom} block on the table; it is {where(s.location[bottom])}")
        if s.held not in (None, top):
            self.free_hand()
        if not self.state.clear(bottom) or self.state.location[bottom] == "block":
            self.liftable(bottom)
        self.liftable(top)
        self.do("stack", top, bottom)

    def tidy(self) -> None:
        self.free_hand()
        loose = sorted((b for b in BLOCKS if self.state.location[b] not in PLACES),
                       key=lambda b: self.state.location[b] != "block")  # stacked tops first: unstacking frees both
        for b in loose:
            place = next((p for p in TIDY_ORDER if self.room(p)), None)
            if place is None:
                raise PlanError(f"there is no room left to put the {b} block away")
            self.put(b, place)
        self.drawer(False)

    def task(self, name: str) -> None:
        task = get_task(name)
        s = self.state
        match task.kind:
            case "drawer":
                self.drawer(task.param("opening"), asked=True)
            case "slider":
                self.slider("left" if task.param("direction") == 1 else "right")
            case "light":
                self.light(task.param("color"), task.param("on"))
            case "lift":
                self.liftable(task.param("block"))
                self.do("lift", task.param("block"))
            case "place":
                if s.held is None:
                    raise PlanError(f"{task.train[0]!r} needs a block in the hand; say which block goes where")
                self.put(s.held, task.param("surface"))
            case "stack":
                if s.held is None:
                    raise PlanError(f"{task.train[0]!r} needs a block in the hand; say which block goes on which")
                base = stack_base(s)
                if base is None:
                    raise PlanError("there is no clear block on the table to stack on")
                self.do("stack", s.held, base)
            case "unstack":
                if not s.stacked_on:
                    self.skipped.append("nothing is stacked")
                    return
                self.free_hand()
                self.do("unstack")
            case "rotate" | "push":
                b = task.param("block")
                self.free_hand()
                if s.location[b] == "block" or not s.clear(b):
                    self.liftable(b)
                self.do(task.kind, b, "left" if task.param("direction") == 1 else "right")

    def slider(self, side: str) -> None:
        if self.state.slider_left == (side == "left"):
            self.skipped.append(f"the sliding door is on the {side} already")
            return
        self.free_hand()
        self.do("move_slider", side)

    def light(self, color: str, on: bool) -> None:
        if self.state.lights[color] == on:
            self.skipped.append(f"the {color} light is {'on' if on else 'off'} already")
            return
        self.free_hand()
        self.do("push_button", color)

    def achieve(self, goal: Goal) -> None:
        match goal.kind:
            case "light":
                self.light(*goal.args)
            case "toggle":
                self.free_hand()
                self.do("push_button", goal.args[0])
            case "drawer":
                self.drawer(goal.args[0], asked=True)
            case "slider":
                self.slider(goal.args[0])
            case "put":
                self.put(*goal.args)
            case "stack":
                self.stack(*goal.args)
            case "lift":
                self.liftable(goal.args[0])
                self.do("lift", goal.args[0])
            case "task":
                self.task(goal.args[0])
            case "tidy":
                self.tidy()


def plan_goals(goals: list[Goal] | tuple[Goal, ...], state: SymbolicState, instruction: str = "") -> Plan:
    """The plan that reaches the goals in turn from the state; PlanError naming the goal that cannot be met."""
    draft = _Draft(state, frozenset(g.args[1] for g in goals if g.kind == "put"))
    for index, goal in enumerate(goals):
        draft.goal = index
        try:
            draft.achieve(goal)
        except NotUnderstood:
            raise
        except PlanError as exc:
            raise PlanError(f"cannot do {goal.text!r} here: {exc}") from None
    return Plan(instruction, "offline", state_line(state), draft.calls, draft.steps, draft.skipped, tuple(goals))


class OfflinePlanner:
    """The built-in planner (the default backend)."""

    name = "offline"

    def plan(self, instruction: str, state: SymbolicState) -> Plan:
        return plan_goals(understand(instruction), state, instruction)

    def replan(self, plan: Plan, failed: int, state: SymbolicState) -> Plan:
        """The goals from the failed step's one on, from the state now (those done since are skipped)."""
        first = plan.steps[failed].goal if failed < len(plan.steps) else len(plan.goals)
        return plan_goals(plan.goals[first:], state, plan.instruction)

    def unfinished(self, plan: Plan, state: SymbolicState) -> Plan:
        """The goals that state a lasting fact (not actions such as rotating), from the first that does not hold
        now (one superseded by a later goal about the same thing, "open the drawer ... close the drawer", is that
        one's to check) on: the later ones again too, since reaching the first may undo them."""
        goals = [g for g in plan.goals if _lasting(g)]
        for i, goal in enumerate(goals):
            if not _goal_holds(goal, state, set().union(*(_concerns(g) for g in goals[i + 1:]))):
                return plan_goals(goals[i:], state, plan.instruction)
        return plan_goals([], state, plan.instruction)


def _as_fact(goal: Goal) -> Goal:
    """A catalog wording for the drawer, the door or a light as the goal of the fact it makes."""
    if goal.kind != "task":
        return goal
    task = get_task(goal.args[0])
    match task.kind:
        case "drawer":
            return Goal("drawer", (task.param("opening"),), goal.text)
        case "slider":
            return Goal("slider", ("left" if task.param("direction") == 1 else "right",), goal.text)
        case "light":
            return Goal("light", (task.param("color"), task.param("on")), goal.text)
    return goal


def _lasting(goal: Goal) -> bool:
    """Whether the goal is a fact the end state can be checked for (an action such as a push is not)."""
    return _as_fact(goal).kind in ("light", "drawer", "slider", "put", "stack", "tidy")


def _concerns(goal: Goal) -> set[tuple[str, ...]]:
    """What the goal's fact is about: the drawer, the door, a light, a block."""
    goal = _as_fact(goal)
    match goal.kind:
        case "light":
            return {("light", goal.args[0])}
        case "drawer" | "slider":
            return {(goal.kind,)}
        case "put" | "stack":
            return {("block", goal.args[0])}
        case "tidy":
            return {("block", b) for b in BLOCKS} | {("drawer",)}
    return set()


def _goal_holds(goal: Goal, state: SymbolicState, later: set[tuple[str, ...]]) -> bool:
    """Whether a lasting goal holds in the state; what a later goal is about (`later`) is that goal's to check."""
    goal = _as_fact(goal)
    if goal.kind == "tidy":
        return all(state.location[b] in PLACES for b in BLOCKS if ("block", b) not in later) and (
            ("drawer",) in later or not state.drawer_open)
    if _concerns(goal) & later:
        return True
    match goal.kind, goal.args:
        case "light", (color, on):
            return state.lights[color] == on
        case "drawer", (opening,):
            return state.drawer_open == opening
        case "slider", (side,):
            return state.slider_left == (side == "left")
        case "put", (b, place):
            return state.location[b] == place
        case "stack", (top, bottom):
            return state.stacked_on.get(top) == bottom
    return True
