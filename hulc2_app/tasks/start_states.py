"""Seeded valid start states for a task: a layout whose symbolic state satisfies its preconditions."""

from __future__ import annotations

import numpy as np

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim import layout
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.facts import At, DrawerOpen, Holding, LightOn, SliderLeft, StackBase, Stacked
from hulc2_app.tasks.symbolic import satisfied, symbolic_from_layout


class StartStateError(Hulc2Error, RuntimeError):
    """No valid start state was found for the task."""


def _pins(task: Task, rng: np.random.Generator) -> dict:
    """Sampler constraints that make the task's preconditions likely (they are then checked)."""
    pins: dict = {}
    placements: dict[str, str] = {}
    for fact in task.requires:
        match fact:
            case DrawerOpen(value):
                pins["drawer_open"] = value
            case SliderLeft(value):
                pins["slider_left"] = value
            case LightOn(color, on):
                pins["lights"] = {c: bool(rng.random() < 0.5) for c in layout.LIGHTS} | {color: on}
            case At(block, surface):
                placements[block] = surface
            case Holding():
                pins["held"] = str(rng.choice(layout.BLOCKS))
            case Stacked():
                top, bottom = rng.choice(layout.BLOCKS, size=2, replace=False)
                pins["stack"] = (str(top), str(bottom))
            case StackBase():
                base = str(rng.choice([b for b in layout.BLOCKS if b != pins.get("held")]))
                placements[base] = "table"
    if task.param("surface") == "drawer":
        pins["drawer_open"] = True
    if placements:
        pins["placements"] = placements
    return pins


def sample_start(task: Task, rng: np.random.Generator, max_tries: int = 500) -> layout.SceneLayout:
    """A layout from which the task's preconditions hold, drawn from rng."""
    for _ in range(max_tries):
        scene = layout.sample_layout(rng, **_pins(task, rng))
        if satisfied(symbolic_from_layout(scene), task.requires):
            return scene
    raise StartStateError(f"no valid start state found for {task.name} in {max_tries} tries")
