"""Preconditions and effects as typed facts: what the catalog states about each task, what the start
states, play and the chain sampler check, and what the planner reasons over.

A precondition is a fact about the symbolic state (tasks/symbolic.py `holds`); an effect is how a
task changes it (`apply_effects`). Facts are frozen dataclasses, so a misspelt one fails on import,
not in the middle of a benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HandFree:
    """The gripper holds nothing."""


@dataclass(frozen=True)
class Holding:
    """The gripper holds a block (any)."""


@dataclass(frozen=True)
class DrawerOpen:
    """The drawer is open (value True) or closed; as an effect, it becomes so."""

    value: bool


@dataclass(frozen=True)
class SliderLeft:
    """The sliding door is on the left (value True) or on the right; as an effect, it becomes so."""

    value: bool


@dataclass(frozen=True)
class LightOn:
    """The light of that colour is on (on True) or off; as an effect, it becomes so."""

    color: str
    on: bool


@dataclass(frozen=True)
class At:
    """The block rests on the surface."""

    block: str
    surface: str


@dataclass(frozen=True)
class Clear:
    """Nothing is stacked on the block."""

    block: str


@dataclass(frozen=True)
class PushRoom:
    """The table has a free corridor to push the block in that direction (+1 left, -1 right)."""

    block: str
    direction: int


@dataclass(frozen=True)
class SurfaceFree:
    """The surface has room for one more block."""

    surface: str


@dataclass(frozen=True)
class StackBase:
    """Some clear block rests on the table besides the held one (`symbolic.stack_base` names it)."""


@dataclass(frozen=True)
class Stacked:
    """Some block rests on another (`symbolic.stack_top` names the top one)."""


@dataclass(frozen=True)
class Hold:
    """Effect: the gripper now holds the block (lifted off wherever it was)."""

    block: str


@dataclass(frozen=True)
class Put:
    """Effect: the held block now rests on the surface."""

    surface: str


@dataclass(frozen=True)
class Stack:
    """Effect: the held block now rests on `symbolic.stack_base` of the state before."""


@dataclass(frozen=True)
class Unstack:
    """Effect: `symbolic.stack_top` of the state before now rests on the table."""


@dataclass(frozen=True)
class Moved:
    """Effect: the block moved on the table (rotated or pushed): where exactly is not known symbolically."""

    block: str


Precondition = HandFree | Holding | DrawerOpen | SliderLeft | LightOn | At | Clear | PushRoom | SurfaceFree | StackBase | Stacked
Effect = DrawerOpen | SliderLeft | LightOn | Hold | Put | Stack | Unstack | Moved
