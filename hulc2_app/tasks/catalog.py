"""The task catalog: every task as data (category, preconditions, effects, language templates).

Preconditions and effects are typed facts (tasks/facts.py) interpreted by tasks/symbolic.py, so the
chain sampler, the play generator and the planner all read the same facts. Each task has training paraphrases and
at least one held-out evaluation paraphrase that training never sees.
"""

from __future__ import annotations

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
        train=(
            f"lift the {block} block {_SURFACE_ALT[surface]}",
            f"pick up the {block} block {where}",
            f"grasp the {block} block {where} and lift it",
        ),
        eval=(f"take the {block} block that is {where} and raise it",),
    )


def _place(surface: str) -> Task:
    into = _SURFACE_WORDS[surface][1]
    requires: list[Precondition] = [Holding(), SurfaceFree(surface)]
    if surface == "drawer":
        requires.append(DrawerOpen(True))
    verb = "put" if surface != "drawer_top" else "set"
    return Task(
        name=f"place_in_{surface}",
        category="place",
        kind="place",
        params=(("surface", surface),),
        requires=tuple(requires),
        effects=(Put(surface),),
        train=(
            f"place the block {into}",
            f"{verb} the grasped block {into}",
            f"put down the block you hold {into}",
        ),
        eval=(f"release the object you are holding {into}",),
    )


def _catalog() -> tuple[Task, ...]:
    tasks: list[Task] = [
        Task("open_drawer", "drawer", "drawer", (("opening", True),),
             (HandFree(), DrawerOpen(False)), (DrawerOpen(True),),
             ("open the drawer", "pull the drawer open", "pull the handle to open the drawer"),
             ("slide the drawer out",)),
        Task("close_drawer", "drawer", "drawer", (("opening", False),),
             (HandFree(), DrawerOpen(True)), (DrawerOpen(False),),
             ("close the drawer", "push the drawer shut", "push the handle to close the drawer"),
             ("slide the drawer back in",)),
        Task("move_slider_left", "slider", "slider", (("direction", 1),),
             (HandFree(), SliderLeft(False)), (SliderLeft(True),),
             ("move the sliding door to the left", "slide the door to the left", "push the sliding door left"),
             ("shift the door of the cabinet leftwards",)),
        Task("move_slider_right", "slider", "slider", (("direction", -1),),
             (HandFree(), SliderLeft(True)), (SliderLeft(False),),
             ("move the sliding door to the right", "slide the door to the right", "push the sliding door right"),
             ("shift the door of the cabinet rightwards",)),
    ]
    for color in LIGHTS:
        for on in (True, False):
            state = "on" if on else "off"
            tasks.append(Task(
                f"turn_{state}_{color}_light", "light", "light", (("color", color), ("on", on)),
                (HandFree(), LightOn(color, not on)), (LightOn(color, on),),
                (f"turn {state} the {color} light", f"press the {color} button to switch the {color} light {state}",
                 f"switch {state} the {color} lamp"),
                (f"make the {color} light go {state}" if not on else f"light up the {color} lamp",),
            ))
    for block in BLOCKS:
        for surface in SURFACES:
            tasks.append(_lift(block, surface))
    for surface in ("drawer", "drawer_top", "slider", "container"):
        tasks.append(_place(surface))
    tasks.append(Task(
        "stack_block", "stack", "stack", (),
        (Holding(), StackBase()), (Stack(),),
        ("stack the block on top of another block", "put the grasped block on the other block",
         "place the block on top of a block"),
        ("build a tower with the block you hold",),
    ))
    tasks.append(Task(
        "unstack_block", "stack", "unstack", (),
        (HandFree(), Stacked()), (Unstack(),),
        ("take the top block off the stack", "unstack the blocks", "remove the block from the stack"),
        ("separate the stacked blocks",),
    ))
    for block in BLOCKS:
        for direction, side in ((1, "left"), (-1, "right")):
            tasks.append(Task(
                f"rotate_{block}_block_{side}", "rotate", "rotate", (("block", block), ("direction", direction)),
                (HandFree(), At(block, "table"), Clear(block)),
                (Moved(block),),
                (f"rotate the {block} block to the {side}", f"turn the {block} block {side}",
                 f"take the {block} block and rotate it to the {side}"),
                (f"twist the {block} block towards the {side}",),
            ))
            tasks.append(Task(
                f"push_{block}_block_{side}", "push", "push", (("block", block), ("direction", direction)),
                (HandFree(), At(block, "table"), Clear(block), PushRoom(block, direction)),
                (Moved(block),),
                (f"push the {block} block to the {side}", f"slide the {block} block {side}",
                 f"nudge the {block} block towards the {side}"),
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
