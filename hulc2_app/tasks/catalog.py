"""The task catalog: every task as data (category, preconditions, effects, language templates).

Preconditions and effects are typed facts (tasks/facts.py) interpreted by tasks/symbolic.py, so the
chain sampler, the play generator and the planner all read the same facts. Each task has training paraphrases and
at least one held-out evaluation paraphrase that training never sees.

The training paraphrases (22-66 a task) come from a small grammar (_compose): each family's sentence frames
with the ways people name the action, the object, the place and the direction (rotate/turn/twist/spin,
block/cube, lamp/light/LED, table/desk, left/leftwards/to the left side, clockwise, polite and terse forms),
the same frames for sibling tasks. `hulc2-app language check` measures how far a new wording lands on its
task by the sentence encoder the models use.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from hulc2_app.sim.layout import BLOCKS, LIGHTS, SURFACES
from hulc2_app.tasks.facts import (
    At,
    Clear,
    DrawerOpen,
    Effect,
    HandFree,
    Hold,
    Holding,
    LightOn,
    Moved,
    Precondition,
    PushRoom,
    Put,
    SliderLeft,
    Stack,
    StackBase,
    Stacked,
    SurfaceFree,
    Unstack,
)


@dataclass(frozen=True)
class Task:
    """One task of the catalog."""

    name: str
    category: str
    kind: str  # which oracle predicate and which skill
    params: tuple[tuple[str, object], ...]
    requires: tuple[Precondition, ...]
    effects: tuple[Effect, ...]
    train: tuple[str, ...]
    eval: tuple[str, ...]

    def param(self, key: str, default: object = None) -> object:
        return dict(self.params).get(key, default)

    def to_dict(self) -> dict:
        return {"name": self.name, "category": self.category, "train": list(self.train), "eval": list(self.eval)}


def _unique(*texts: str) -> tuple[str, ...]:
    """The wordings in the order written, each once."""
    return tuple(dict.fromkeys(" ".join(t.split()) for t in texts))


def _compose(*frames: str, **slots: str | tuple[str, ...]) -> tuple[str, ...]:
    """Every frame with every combination of the slot words it names, frame by frame in the order written, each
    wording once: _compose("{verb} the {what}", verb=("open", "pull out"), what="drawer"). A slot's words may
    name other slots of a single word ("to the {side}"), filled in after."""
    choices = {k: (v,) if isinstance(v, str) else v for k, v in slots.items()}
    out = []
    for frame in frames:
        names = [n for n in choices if "{" + n + "}" in frame]
        for values in itertools.product(*(choices[n] for n in names)):
            text = frame.format_map(dict(zip(names, values, strict=True)))
            while "{" in text:  # a slot word naming another slot
                text = text.format_map({k: v[0] for k, v in choices.items() if len(v) == 1})
            out.append(text)
    return _unique(*out)


# The grammar: each family's sentence frames and their slots' words. Sibling tasks (left and right, on and off,
# one surface and another) share their frames, so what tells them apart is the words that differ: a new wording
# lies nearest to the frame it resembles, and there to the sibling whose words it uses. The first wording of each
# task is its canonical one (the Suggestions, a recording's suggested paraphrase, the expert's instruction).
POLITE = ("please", "could you", "can you")

# How a surface is named in instructions: (where it is, where to put it).
_SURFACE_WORDS = {
    "table": ("on the table", "on the table"),
    "drawer": ("in the drawer", "in the drawer"),
    "drawer_top": ("on top of the drawer", "on top of the drawer"),
    "slider": ("in the sliding cabinet", "in the sliding cabinet"),
    "container": ("in the container", "into the container"),
}
_SURFACE_ALT = {
    "table": "from the table",
    "drawer": "out of the drawer",
    "drawer_top": "from the drawer's top",
    "slider": "from the shelf behind the sliding door",
    "container": "out of the container",
}
# Where a block is (lifting), where it is taken from, where it goes (placing): three more ways each.
_SURFACE_AT = {
    "table": ("on the table", "on the desk", "lying on the table"),
    "drawer": ("inside the drawer", "in the open drawer", "lying in the drawer"),
    "drawer_top": ("on the top of the drawer", "on the cabinet top", "lying on top of the drawer"),
    "slider": ("inside the sliding cabinet", "on the shelf behind the sliding door", "on the shelf"),
    "container": ("inside the container", "in the box", "lying in the container"),
}
_SURFACE_FROM = {
    "table": ("off the table", "off the desk", "from the desk"),
    "drawer": ("from the drawer", "from inside the drawer", "out of the open drawer"),
    "drawer_top": ("off the top of the drawer", "off the drawer top", "from the cabinet top"),
    "slider": ("out of the sliding cabinet", "from behind the sliding door", "off the shelf"),
    "container": ("from the container", "out of the box", "from inside the container"),
}
_SURFACE_INTO = {
    "drawer": ("into the drawer", "inside the open drawer", "in the drawer"),
    "drawer_top": ("onto the top of the drawer", "on the drawer top", "onto the cabinet top"),
    "slider": ("into the sliding cabinet", "onto the shelf", "into the cupboard"),
    "container": ("in the container", "inside the box", "into the box"),
}


def _lift_wordings(block: str, surface: str) -> tuple[str, ...]:
    where = _SURFACE_WORDS[surface][0]
    return _compose(
        "lift the {block} block {alt}", "pick up the {block} block {where}", "grasp the {block} block {where} and lift it",
        "{pick} the {block} block {at}", "{take} the {block} cube {source}",
        "{polite} pick up the {block} block {where}", "lift {block} block {where}",
        "find the {block} block {where} and pick it up", "get the {block} block {source} and hold it up",
        block=block, where=where, alt=_SURFACE_ALT[surface], at=(where, *_SURFACE_AT[surface]),
        source=_SURFACE_FROM[surface], pick=("pick up", "lift", "grab", "grasp"), take=("lift", "take", "raise", "pick up"),
        polite=POLITE[:2],
    )


def _lift(block: str, surface: str) -> Task:
    where = _SURFACE_WORDS[surface][0]
    requires: list[Precondition] = [HandFree(), At(block, surface), Clear(block)]
    if surface == "drawer":
        requires.append(DrawerOpen(True))
    return Task(
        name=f"lift_{block}_block_{surface}",
        category="lift",
        kind="lift",
        params=(("block", block), ("surface", surface)),
        requires=tuple(requires),
        effects=(Hold(block),),
        train=_lift_wordings(block, surface),
        eval=(f"take the {block} block that is {where} and raise it",),
    )


def _place_wordings(surface: str) -> tuple[str, ...]:
    return _compose(
        "place the block {into}", "{verb} the grasped block {into}", "put down the block you hold {into}",
        "{put} the {held} {to}", "set the {held} down {at}", "let go of the block {where}",
        "{polite} put the block {into}", "place block {into}", "carry the block over and set it down {at}",
        into=_SURFACE_WORDS[surface][1], where=_SURFACE_WORDS[surface][0], verb="put" if surface != "drawer_top" else "set",
        put=("put", "place", "drop"), held=("block", "cube you are holding"), to=_SURFACE_INTO[surface],
        at=_SURFACE_AT[surface][:2], polite=POLITE[:2],
    )


def _place(surface: str) -> Task:
    into = _SURFACE_WORDS[surface][1]
    requires: list[Precondition] = [Holding(), SurfaceFree(surface)]
    if surface == "drawer":
        requires.append(DrawerOpen(True))
    return Task(
        name=f"place_in_{surface}",
        category="place",
        kind="place",
        params=(("surface", surface),),
        requires=tuple(requires),
        effects=(Put(surface),),
        train=_place_wordings(surface),
        eval=(f"release the object you are holding {into}",),
    )


def _drawer_wordings(opening: bool) -> tuple[str, ...]:
    if opening:
        verb, state, move = ("open", "pull out", "open up"), ("open", "out"), "pull"
        first = ("open the drawer", "pull the drawer open", "pull the handle to open the drawer")
    else:
        verb, state, move = ("close", "shut", "push in"), ("shut", "closed", "in"), "push"
        first = ("close the drawer", "push the drawer shut", "push the handle to close the drawer")
    return _compose(
        *first, "{verb} the {drawer}", "{move} the {drawer} {state}", "grab the drawer handle and {move} the drawer {state}",
        "{polite} {verb1} the drawer", "drawer {state1}", "{verb1} drawer", "{verb1} the drawer all the way",
        "get the drawer {state1}", "the drawer should be {state1}",
        "pull the drawer towards you" if opening else "push the drawer back into the cabinet",
        verb=verb, verb1=verb[0], state=state, state1="open" if opening else "closed", move=move,
        drawer=("drawer", "cabinet drawer"), polite=POLITE,
    )


def _slider_wordings(side: str) -> tuple[str, ...]:
    return _compose(
        "move the sliding door to the {side}", "slide the door to the {side}", "push the sliding door {side}",
        "{move} the {door} {direction}", "{move} the sliding door to the {side} side", "pull the sliding door to the {side}",
        "{polite} move the sliding door to the {side}", "sliding door {side}", "slide the sliding door all the way to the {side}",
        "grab the knob and slide the door {side}",
        side=side, move=("move", "slide", "push"), door=("sliding door", "cabinet door", "slider"),
        direction=("to the {side}", "{side}", "{side}wards"), polite=POLITE[:2],
    )


def _light_wordings(color: str, on: bool) -> tuple[str, ...]:
    state = "on" if on else "off"
    return _compose(
        "turn {state} the {color} light", "press the {color} button to switch the {color} light {state}",
        "switch {state} the {color} lamp",
        "{turn} {state} the {color} {lamp}", "{turn} the {color} {lamp} {state}", "{color} {lamp} {state}",
        "press the {color} button to turn the {color} {lamp} {state}", "toggle the {color} light {state}",
        "push the {color} button so the {color} light {comes}", "{polite} turn {state} the {color} light",
        "the {color} light should be {state}", "power {state} the {color} lamp", "{other}",
        state=state, color=color, turn=("turn", "switch"), lamp=("light", "lamp", "LED"), polite=POLITE[:2],
        comes="comes on" if on else "goes out",
        other=("make the {color} lamp shine", "activate the {color} light") if on else
              ("put out the {color} lamp", "deactivate the {color} light"),
    )


_STACK = _compose(
    "stack the block on top of another block", "put the grasped block on the other block",
    "place the block on top of a block",
    "{put} the {held} on top of {other}", "{polite} stack the block on the other block",
    "stack the blocks on each other",
    "pile the block onto another block", "make a stack with the block you are holding", "build a stack of two blocks",
    "put one block on top of another", "balance the block on top of another block", "stack block",
    put=("stack", "put", "place", "set"), held=("block", "cube you are holding"), other=("another block", "the other block"),
    polite=POLITE[:2],
)
_UNSTACK = _compose(
    "take the top block off the stack", "unstack the blocks", "remove the block from the stack",
    "{take} the top block off the {stack}", "remove the top block from the {stack}", "unstack the {blocks}",
    "{polite} unstack the blocks", "unstack block",
    "take the upper block off the lower one", "take the stack apart", "break up the stack", "dismantle the stack of blocks",
    "take down the stack", "remove the top cube from the pile", "undo the stack", "put the stacked block back on the table",
    take=("take", "lift", "pull"), stack=("stack", "other block", "block below it"),
    blocks=("cubes", "stacked blocks"), polite=POLITE[:2],
)


def _rotate_wordings(block: str, side: str) -> tuple[str, ...]:
    # direction 1 ("left") is a positive yaw about the world's up axis (z): counterclockwise seen from above, as a
    # person standing at the table sees it; -1 ("right") clockwise. Said alone or with the side.
    turns = ("counterclockwise", "counter-clockwise", "anticlockwise") if side == "left" else ("clockwise",)
    return _compose(
        "rotate the {block} block to the {side}", "turn the {block} block {side}",
        "take the {block} block and rotate it to the {side}",
        "{rotate} the {block} {thing} {direction}", "{rotate} the {block} one to the {side}",
        "{rotate} the {block} block in place to the {side}",
        "turn the {block} block on the spot, {turn} to the {side}",
        "twist the {block} cube {turn} to the {side} without moving it",
        "give the {block} block a quarter turn to the {side}",
        "rotate the {block} block ninety degrees {turn}, to the {side}",
        "{polite} rotate the {block} block to the {side}", "rotate {block} block {side}",
        "grab the {block} block and twist it to the {side}", "rotate the {block} cube to the {side} where it stands",
        block=block, side=side, rotate=("rotate", "turn", "twist", "spin"), thing=("block", "cube"),
        direction=("to the {side}", "{side}", "{turn} to the {side}", *turns),
        turn=turns[0], polite=POLITE[:2],
    )


def _push_wordings(block: str, side: str) -> tuple[str, ...]:
    return _compose(
        "push the {block} block to the {side}", "slide the {block} block {side}", "nudge the {block} block towards the {side}",
        "{push} the {block} {thing} {direction}", "{push} the {block} one to the {side}",
        "{push} the {block} block to the {side} side",
        "slide the {block} block along the table to the {side}", "push the {block} cube across the table to the {side}",
        "give the {block} block a push to the {side}", "{polite} push the {block} block to the {side}",
        "push {block} block {side}", "slide the {block} block sideways to the {side}",
        "move the {block} cube a few centimetres to the {side}",
        block=block, side=side, push=("push", "slide", "shove", "nudge", "move"), thing=("block", "cube"),
        direction=("to the {side}", "{side}", "{side}wards"), polite=POLITE[:2],
    )


def _catalog() -> tuple[Task, ...]:
    tasks: list[Task] = [
        Task("open_drawer", "drawer", "drawer", (("opening", True),),
             (HandFree(), DrawerOpen(False)), (DrawerOpen(True),), _drawer_wordings(True),
             ("slide the drawer out",)),
        Task("close_drawer", "drawer", "drawer", (("opening", False),),
             (HandFree(), DrawerOpen(True)), (DrawerOpen(False),), _drawer_wordings(False),
             ("slide the drawer back in",)),
        Task("move_slider_left", "slider", "slider", (("direction", 1),),
             (HandFree(), SliderLeft(False)), (SliderLeft(True),), _slider_wordings("left"),
             ("shift the door of the cabinet leftwards",)),
        Task("move_slider_right", "slider", "slider", (("direction", -1),),
             (HandFree(), SliderLeft(True)), (SliderLeft(False),), _slider_wordings("right"),
             ("shift the door of the cabinet rightwards",)),
    ]
    for color in LIGHTS:
        for on in (True, False):
            state = "on" if on else "off"
            tasks.append(Task(
                f"turn_{state}_{color}_light", "light", "light", (("color", color), ("on", on)),
                (HandFree(), LightOn(color, not on)), (LightOn(color, on),),
                _light_wordings(color, on),
                (f"make the {color} light go {state}" if not on else f"light up the {color} lamp",),
            ))
    for block in BLOCKS:
        for surface in SURFACES:
            tasks.append(_lift(block, surface))
    for surface in ("drawer", "drawer_top", "slider", "container"):
        tasks.append(_place(surface))
    tasks.append(Task(
        "stack_block", "stack", "stack", (),
        (Holding(), StackBase()), (Stack(),), _STACK,
        ("build a tower with the block you hold",),
    ))
    tasks.append(Task(
        "unstack_block", "stack", "unstack", (),
        (HandFree(), Stacked()), (Unstack(),), _UNSTACK,
        ("separate the stacked blocks",),
    ))
    for block in BLOCKS:
        for direction, side in ((1, "left"), (-1, "right")):
            tasks.append(Task(
                f"rotate_{block}_block_{side}", "rotate", "rotate", (("block", block), ("direction", direction)),
                (HandFree(), At(block, "table"), Clear(block)),
                (Moved(block),), _rotate_wordings(block, side),
                (f"twist the {block} block towards the {side}",),
            ))
            tasks.append(Task(
                f"push_{block}_block_{side}", "push", "push", (("block", block), ("direction", direction)),
                (HandFree(), At(block, "table"), Clear(block), PushRoom(block, direction)),
                (Moved(block),), _push_wordings(block, side),
                (f"shove the {block} block over to the {side}",),
            ))
    return tuple(tasks)


CATALOG: tuple[Task, ...] = _catalog()
TASKS: dict[str, Task] = {t.name: t for t in CATALOG}
CATEGORIES: tuple[str, ...] = tuple(dict.fromkeys(t.category for t in CATALOG))


def get_task(name: str) -> Task:
    """The task of that name, or a KeyError listing the known names."""
    try:
        return TASKS[name]
    except KeyError:
        raise KeyError(f"unknown task {name!r}; known tasks: {', '.join(TASKS)}") from None


def wording_key(text: str) -> str:
    """A text as it is compared with the catalog's wordings: lower case, no final stop, single spaces."""
    return " ".join(text.lower().rstrip(".!? ").split())


_CATALOG_KEYS = {t.name: frozenset(wording_key(w) for w in t.train + t.eval) for t in CATALOG}
HELD_OUT_KEYS = frozenset(wording_key(w) for t in CATALOG for w in t.eval)


def training_wordings(task: str | None, text: str) -> tuple[str, ...]:
    """The wordings training may give a window of this task that was worded `text` (the policy's and the affordance
    model's samplers draw one anew for every sample): any of its task's training wordings when `text` is one of its
    catalog wordings (auto-annotation and the suggestions word windows from the catalog; a held-out one is never
    trained on), else the text as it was typed, or none when it is another task's held-out wording."""
    key = wording_key(text)
    if task in _CATALOG_KEYS and key in _CATALOG_KEYS[task]:
        return TASKS[task].train
    return () if key in HELD_OUT_KEYS else (text,)
