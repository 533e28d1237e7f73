"""Reading an instruction as goals, for the offline planner (planning/offline.py grounds them).

Clause by clause, in the order said ("A then B", "A and B", "in this order"): any catalog wording (training or
held-out) is its task; beyond the catalog the lights ("turn off all the lights"), the drawer, the sliding door,
blocks into places ("put the red block in the drawer", "store the red and blue blocks in the cabinet", "in it",
"inside" and "there" for the place said last), stacking one block on another, lifting, rotating and pushing a
named block, and "tidy up". What it cannot read it refuses, quoting the part.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hulc2_app.planning.api import PLACES, PlanError
from hulc2_app.planning.plan import checked_instruction
from hulc2_app.sim.layout import BLOCKS, LIGHTS
from hulc2_app.tasks.catalog import CATALOG, get_task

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
