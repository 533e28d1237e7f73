"""The built-in planner: abstract instructions to skill calls by rules over the symbolic state, no model.

An instruction is read as goals, clause by clause, in the order said ("A then B", "A and B", "in this
order"): any catalog wording (training or held-out) is its task; beyond the catalog it knows lights
("turn off all the lights", "switch on the red and blue lamps"), the drawer and the sliding door, blocks
into places ("put the red block in the drawer", "store the red and blue blocks in the cabinet"), stacking
one block on another, lifting, rotating and pushing a named block, and "tidy up". Each goal is then grounded
in the state as the plan so far leaves it: what already holds is skipped, preconditions are added (a held
block is put away before the hand is needed, the drawer opened before a block goes in or comes out of it,
a stack taken apart before its lower block is moved). What it cannot read or cannot do here it refuses
with a message saying which part and why. Deterministic: the same instruction and state give the same plan.

Tidy up: every block that is not stored (on the table, stacked, in the hand) goes to a storage place with
room, the drawer first, then the sliding cabinet's shelf, the container and the top of the drawer; blocks
already stored stay; the drawer ends closed.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hulc2_app.agent.plan_prompt import state_line
from hulc2_app.agent.planner import Plan, checked_instruction
from hulc2_app.agent.skills_api import PLACES, PlanError, SkillCall, Step, ground_call, where
from hulc2_app.sim.layout import BLOCKS, LIGHTS, REGIONS
from hulc2_app.tasks.catalog import CATALOG, get_task
from hulc2_app.tasks.symbolic import SymbolicState, stack_base, stack_top

TIDY_ORDER = ("drawer", "slider", "container", "drawer_top")  # where tidying puts blocks, first with room first
_FREE_ORDER = ("container", "drawer_top", "slider", "drawer")  # where a held block goes when the hand is needed
COLORS = tuple(dict.fromkeys(BLOCKS + LIGHTS))
_COLOR = "|".join(COLORS)


class NotUnderstood(PlanError):
    """An instruction (or a part of it) the offline planner cannot read; the message quotes the part."""


@dataclass(frozen=True)
class Goal:
    """One thing the instruction asks for: kind and arguments, and the words it was read from."""

    kind: str  # light, toggle, drawer, slider, put, stack, lift, task, tidy
    args: tuple = ()
    text: str = ""


def _normalise(text: str) -> str:
    text = text.lower().replace("\u2019", "'").replace("lamps", "lights").replace("lamp", "light")
    text = re.sub(r"[!?\"]", " ", text)
    text = re.sub(r"\b(?:in (?:this|that|the same|the given|the following) order|one after the other|please)\b",
                  " ", text)
    text = re.sub(r"\b(?:again|for me)\b", " ", text)
    return re.sub(r"\s+", " ", text).strip(" .,;:")


_WORDINGS = {_normalise(w): t.name for t in CATALOG for w in t.train + t.eval}
# longest first, so "grasp the red block in the drawer and lift it" is taken before "lift it" could be
_CATALOG_RE = re.compile(r"\b(" + "|".join(re.escape(w) for w in sorted(_WORDINGS, key=len, reverse=True)) + r")\b")
_LIST_RE = re.compile(rf"\b(?:{_COLOR})(?:(?:\s*,\s*(?:and\s+)?|\s+and\s+|\s+or\s+)(?:the\s+)?(?:{_COLOR})\b)+")
_SPLIT_RE = re.compile(r"\s*(?:,?\s*\band then\b|,?\s*\bthen\b|\bafter that\b|\bafterwards\b|\bfinally\b|\bnext\b|"
                       r"\band also\b|;|\.|,?\s*\band\b|,)\s*")
_VERB_RE = re.compile(r"^(?:(?:turn|switch) (?:on|off)|put|place|store|stow|move|stack|rotate|push)\b")
_FILLER_RE = re.compile(r"^(?:(?:first|now|also|lastly|could you|can you|you should|i want you to|go and|"
                        r"and)\s+)+")


def understand(instruction: str) -> list[Goal]:
    """The instruction as goals in the order said; NotUnderstood quoting the first part it cannot read."""
    text = _normalise(checked_instruction(instruction))
    if not text:
        raise NotUnderstood("the instruction is empty; say what the robot should do")
    said: list[str] = []  # catalog wordings, each replaced by <index> so that splitting leaves them whole
    text = _CATALOG_RE.sub(lambda m: f"<{said.append(m.group(1)) or len(said) - 1}>", text)
    text = _LIST_RE.sub(lambda m: "+".join(re.findall(_COLOR, m.group(0))), text)
    goals: list[Goal] = []
    last: str | None = None  # the block "it" refers to
    place: str | None = None  # the place "in it", "inside" or "there" refers to
    verb: str | None = None  # the last clause's verb, for the next if it has none
    for clause in filter(None, (_FILLER_RE.sub("", c).strip() for c in _SPLIT_RE.split(text))):
        if m := re.fullmatch(r"<(\d+)>", clause):
            read = [Goal("task", (_WORDINGS[said[int(m.group(1))]],), said[int(m.group(1))])]
        else:
            drawer_said = any("drawer" in g.text for g in goals)
            read = _clause(clause, last, drawer_said, place)
            if read is None and verb and not _VERB_RE.match(clause):  # "put A in X and B in Y": the verb carries
                read = _clause(f"{verb} {clause}", last, drawer_said, place)
        verb = m.group(0) if read and (m := _VERB_RE.match(read[0].text)) else verb
        if read is None:
            raise NotUnderstood(
                f"the offline planner does not understand {clause!r}; it knows the catalog's wordings, lights "
                "('turn off all the lights'), the drawer, the sliding door, blocks into places ('put the red block "
                "in the drawer'), stacking ('stack the red block on the blue block'), 'tidy up', joined by 'and' or "
                "'then'; a language model backend reads freer instructions")
        goals += read
        last = _referent(read[-1]) or last
        place = _place_of(read[-1]) or place
    return goals


def _place_of(goal: Goal) -> str | None:
    """The place a goal names (what a later "put the blue block in it" means)."""
    if goal.kind == "put":
        return goal.args[1]
    if goal.kind == "task":  # open_drawer, place_in_drawer_top, move_slider_left, lift_red_block_container, ...
        named = [p for p in PLACES if goal.args[0].endswith(p) or goal.args[0].startswith(f"{p}_")
                 or f"_{p}_" in goal.args[0]]
        return max(named, key=len, default=None)
    return {"drawer": "drawer", "slider": "slider"}.get(goal.kind)


def _referent(goal: Goal) -> str | None:
    """The block a goal is about (what a later "it" means)."""
    if goal.kind in ("put", "stack", "lift"):
        return goal.args[0]
    return get_task(goal.args[0]).param("block") if goal.kind == "task" else None


def _colors(text: str, allowed: tuple[str, ...]) -> list[str]:
    return [c for c in re.findall(_COLOR, text) if c in allowed]


def _place(words: str, preposition: str) -> str | None:
    """A place phrase: a surface name, or 'block:<colour>' for on another block."""
    if m := re.fullmatch(rf"(?:the )?({_COLOR})(?: block| one| cube)", words):
        return f"block:{m.group(1)}"
    if re.search(r"\btop of the drawer\b|\bdrawer'?s? top\b|\bdrawer top\b", words) or (
            "drawer" in words and preposition in ("on", "onto", "on top of")):
        return "drawer_top"
    for pattern, place in ((r"\bdrawer\b", "drawer"), (r"\b(?:sliding )?(?:cabinet|shelf|cupboard)\b|\bslider\b",
                                                       "slider"),
                           (r"\b(?:container|box|bin|bowl|tray)\b", "container"), (r"\btable\b", "table")):
        if re.search(pattern, words):
            return place
    return None


def _clause(clause: str, last: str | None, drawer_said: bool = False, place: str | None = None) -> list[Goal] | None:
    """One clause's goals, None if it is not understood (last: the block "it" is; drawer_said: an earlier
    clause named the drawer, the only thing "open it" or "close it" can mean; place: the place named last,
    what "in it", "inside" or "there" mean)."""
    if re.fullmatch(r"(?:tidy|clean)(?: up)?(?: the \w+)?(?: up)?|clear (?:up )?the (?:table|workspace|desk)|"
                    r"put (?:everything|all the blocks|all blocks|the blocks|all the objects) away|"
                    r"put away (?:everything|all the blocks|all blocks|the blocks)|(?:make|leave) the \w+ tidy",
                    clause):
        return [Goal("tidy", (), clause)]
    blocks_named = re.search(r"\b(?:block|blocks|cube|cubes|everything|it|them)\b", clause)
    if re.search(r"\b(?:lights?|buttons?)\b", clause) or re.fullmatch(r"(?:turn|switch) everything (?:on|off)", clause):
        return _lights(clause)
    if "drawer" in clause and not blocks_named or re.fullmatch(r"(?:open|close|shut) it", clause) and drawer_said:
        if re.search(r"\b(?:open|pull)\b", clause):
            return [Goal("drawer", (True,), clause)]
        if re.search(r"\b(?:close|shut|push)\b", clause):
            return [Goal("drawer", (False,), clause)]
        return None
    if re.search(r"\b(?:sliding door|door|slider)\b", clause) and not blocks_named:
        side = re.search(r"\b(left|right)\b", clause)
        return [Goal("slider", (side.group(1),), clause)] if side else None
    verb = r"(?:put|place|move|store|stow|drop|set|bring|pack|hide|keep|stack|get)"
    if place and (m := re.fullmatch(rf"{verb} (?P<what>.+?) (?:in it|into it|inside(?: it)?|in there|there)", clause)):
        return _put(m.group("what"), "in", "", last, clause, place)
    if m := re.fullmatch(rf"{verb} (?:away )?(?P<what>.+?) (?:away )?(?P<prep>into|inside|in|onto|on top of|on|to)"
                         rf" (?P<where>.+)", clause):
        return _put(m.group("what"), m.group("prep"), m.group("where"), last, clause)
    if m := re.fullmatch(rf"(?:lift|pick up|grasp|grab|take|raise|hold|pick) (?:up )?(?:the )?({'|'.join(BLOCKS)}) "
                         r"(?:block|cube)(?: up)?(?: (?:out of|out|from|off) (?:the )?[a-z ]+)?", clause):
        return [Goal("lift", (m.group(1),), clause)]
    for verbs, kind in ((r"rotate|turn|twist|spin", "rotate"), (r"push|slide|nudge|shove|move", "push")):
        if m := re.fullmatch(rf"(?:{verbs}) (?:the )?({'|'.join(BLOCKS)}) (?:block|cube)(?: (?:over )?(?:to(?:wards)? "
                             r"(?:the )?)?|(?: to the| towards the) )?(left|right)(?:wards)?", clause):
            return [Goal("task", (f"{kind}_{m.group(1)}_block_{m.group(2)}",), clause)]
    return None


def _lights(clause: str) -> list[Goal] | None:
    on = re.search(r"\b(on|off)\b", clause) or re.search(r"\blight (up)\b", clause)
    colors = _colors(clause, LIGHTS)
    if not colors and re.search(r"\b(?:all|every|both|each|lights|buttons|everything)\b", clause):
        colors = list(LIGHTS)
    if not colors:
        return None
    if on is None:
        if re.search(r"\b(?:press|push|hit|toggle)\b", clause):
            return [Goal("toggle", (c,), clause) for c in colors]
        return None
    return [Goal("light", (c, on.group(1) != "off"), clause) for c in colors]


def _put(what: str, preposition: str, words: str, last: str | None, clause: str,
         place: str | None = None) -> list[Goal] | None:
    """Blocks into the place the words name (or `place`, one named before)."""
    place = place or _place(words, preposition)
    if place is None:
        return None
    if re.fullmatch(r"(?:everything|all(?: of)? the (?:blocks|objects|cubes)|all blocks|every block|them all|all)",
                    what):
        blocks = list(BLOCKS)
    elif what in ("it", "that", "that block") and last in BLOCKS:
        blocks = [last]
    else:
        blocks = _colors(what, BLOCKS)
        if not blocks or not re.fullmatch(rf"(?:the )?[a-z+]+ (?:blocks?|cubes?|ones?)|(?:the )?(?:{_COLOR})"
                                          rf"(?:\+(?:{_COLOR}))*", what):
            return None
    if place.startswith("block:"):
        return [Goal("stack", (b, place[len("block:"):]), clause) for b in blocks]
    return [Goal("put", (b, place), clause) for b in blocks]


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
