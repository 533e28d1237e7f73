"""The scene as tasks see it: a snapshot of the physical state and the symbolic state derived from it.

A Snapshot holds what the oracle compares (poses, articulations, lights, who touches whom); the
SymbolicState is what preconditions, the chain sampler and the planner reason over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hulc2_app.config import ORACLE
from hulc2_app.sim import layout
from hulc2_app.sim.contacts import block_contacts
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks import facts

PUSH_CLEARANCE = 0.16  # m of free table a push needs in its direction
PUSH_WIDTH = 0.07  # half-width of the corridor a pushed block sweeps


@dataclass(frozen=True)
class Snapshot:
    """The physical facts the oracle needs, at one instant."""

    drawer: float
    slider: float
    lights: dict[str, bool]
    block_pos: dict[str, np.ndarray]
    block_rot: dict[str, np.ndarray]
    block_speed: dict[str, float]
    touching: dict[str, frozenset[str]]  # block -> labels of what it touches
    pads_touching: dict[str, int]  # block -> number of finger pads on it
    tcp: np.ndarray
    gripper_closed: bool

    def held(self) -> str | None:
        """The block both finger pads grip with the gripper closed, if any."""
        if not self.gripper_closed:
            return None
        gripped = [b for b, n in self.pads_touching.items() if n >= 2]
        return gripped[0] if len(gripped) == 1 else None

    def supports(self, block: str) -> frozenset[str]:
        """What holds the block up, robot excluded: surfaces, 'block:<b>' below it, 'floor'."""
        out = set()
        for label in self.touching[block]:
            if label.startswith("block:"):
                other = label[len("block:"):]
                if self.block_pos[other][2] < self.block_pos[block][2] - 0.02:
                    out.add(label)
            elif label not in ("robot", "pad", "furniture"):
                out.add(label)
        return frozenset(out)

    def touches_robot(self, block: str) -> bool:
        return bool({"robot", "pad"} & self.touching[block])


def snapshot(env: PlayTableEnv) -> Snapshot:
    """Read a Snapshot off the environment's current MuJoCo state."""
    touching, pads = block_contacts(env)
    poses = {b: env.block_pose(b) for b in layout.BLOCKS}
    return Snapshot(
        drawer=env.drawer(),
        slider=env.slider(),
        lights=env.lights(),
        block_pos={b: p for b, (p, _) in poses.items()},
        block_rot={b: r for b, (_, r) in poses.items()},
        block_speed={b: env.block_speed(b) for b in layout.BLOCKS},
        touching=touching,
        pads_touching=pads,
        tcp=env.tcp_pose()[0],
        gripper_closed=env.gripper_command < 0,
    )


@dataclass(frozen=True)
class SymbolicState:
    """What preconditions are written against."""

    drawer_open: bool
    slider_left: bool
    lights: dict[str, bool]
    location: dict[str, str]  # block -> surface, 'robot', 'block', 'air' or 'lost'
    stacked_on: dict[str, str]  # top block -> block below it
    held: str | None
    room: dict[str, dict[int, bool]]  # block -> {+1: room to push left, -1: room to push right}

    def clear(self, block: str) -> bool:
        """Nothing is stacked on the block."""
        return block not in self.stacked_on.values()

    def blocks_on(self, surface: str) -> list[str]:
        return [b for b, s in self.location.items() if s == surface]


def block_location(snap: Snapshot, block: str) -> str:
    """The surface a block rests on (or 'robot', 'block', 'air', 'lost')."""
    pos = snap.block_pos[block]
    if pos[2] < ORACLE.lost_below_z or "floor" in snap.touching[block]:
        return "lost"
    if snap.held() == block:
        return "robot"
    supports = snap.supports(block)
    for surface in layout.SURFACES:
        if surface in supports:
            return surface
    if any(s.startswith("block:") for s in supports):
        return "block"
    return "robot" if snap.touches_robot(block) else "air"


def push_room(block_pos: dict[str, np.ndarray], block: str, direction: int) -> bool:
    """Whether the table has a clear corridor to push the block about 13 cm along +-y."""
    pos = block_pos[block]
    (x_lo, y_lo), (x_hi, y_hi) = layout.PUSH_AREA
    end_y = pos[1] + direction * PUSH_CLEARANCE
    if not (x_lo <= pos[0] <= x_hi and y_lo <= end_y <= y_hi):
        return False
    for other, o in block_pos.items():
        if other == block:
            continue
        ahead = (o[1] - pos[1]) * direction
        # The pusher also needs room behind the block to get in.
        if -0.08 < ahead < PUSH_CLEARANCE + 0.06 and abs(o[0] - pos[0]) < PUSH_WIDTH + 0.02:
            return False
    return True


def symbolic(snap: Snapshot) -> SymbolicState:
    """Derive the symbolic state from a snapshot."""
    location = {b: block_location(snap, b) for b in layout.BLOCKS}
    stacked = {}
    for b in layout.BLOCKS:
        below = [s[len("block:"):] for s in snap.supports(b) if s.startswith("block:")]
        if location[b] == "block" and len(below) == 1:
            stacked[b] = below[0]
    return _state(snap.drawer, snap.slider, snap.lights, location, stacked, snap.held(), snap.block_pos)


def _state(drawer: float, slider: float, lights: dict[str, bool], location: dict[str, str],
           stacked: dict[str, str], held: str | None, block_pos: dict[str, np.ndarray]) -> SymbolicState:
    """The symbolic state from its facts; push corridors are computed from the block positions."""
    room = {
        b: {d: location[b] == "table" and b not in stacked.values() and push_room(block_pos, b, d) for d in (1, -1)}
        for b in layout.BLOCKS
    }
    return SymbolicState(
        drawer_open=drawer > ORACLE.drawer_open_above,
        slider_left=slider > ORACLE.slider_left_above,
        lights=dict(lights),
        location=location,
        stacked_on=stacked,
        held=held,
        room=room,
    )


# ---------------------------------------------------------------- preconditions and effects
def stack_base(state: SymbolicState) -> str | None:
    """The block a held block is stacked on: the first clear one on the table (in BLOCKS order), so the
    stack skill and the effect agree on it."""
    return next((b for b in layout.BLOCKS if b != state.held and state.location[b] == "table" and state.clear(b)),
                None)


def stack_top(state: SymbolicState) -> str | None:
    """The block unstacking takes off: the first (in BLOCKS order) that rests on a block and has nothing on it."""
    return next((b for b in layout.BLOCKS if b in state.stacked_on and state.clear(b)), None)


def holds(state: SymbolicState, fact: facts.Precondition) -> bool:
    """Whether one precondition of the catalog (tasks/catalog.py) holds in the state."""
    match fact:
        case facts.HandFree():
            return state.held is None
        case facts.Holding():
            return state.held is not None
        case facts.DrawerOpen(value):
            return state.drawer_open == value
        case facts.SliderLeft(value):
            return state.slider_left == value
        case facts.LightOn(color, on):
            return state.lights[color] == on
        case facts.At(block, surface):
            return state.location[block] == surface
        case facts.Clear(block):
            return state.clear(block)
        case facts.PushRoom(block, direction):
            return state.room[block][direction]
        case facts.SurfaceFree(surface):
            return len(state.blocks_on(surface)) < layout.REGIONS[surface].max_blocks
        case facts.StackBase():
            return stack_base(state) is not None
        case facts.Stacked():
            return bool(state.stacked_on)
    raise TypeError(f"{fact!r} is not a precondition")


def satisfied(state: SymbolicState, requires: tuple[facts.Precondition, ...]) -> bool:
    return all(holds(state, r) for r in requires)


def apply_effects(state: SymbolicState, effects: tuple[facts.Effect, ...]) -> SymbolicState:
    """The symbolic state a task leaves behind (what the chain sampler plans with).

    Moving a block on the table invalidates every push corridor: the sampler cannot know the new
    geometry, so it assumes none (conservative; the real scene is re-read when chains run).
    """
    location = dict(state.location)
    stacked = dict(state.stacked_on)
    lights = dict(state.lights)
    held = state.held
    drawer_open, slider_left = state.drawer_open, state.slider_left
    rooms_valid = True
    for effect in effects:
        match effect:
            case facts.DrawerOpen(value):
                drawer_open = value
            case facts.SliderLeft(value):
                slider_left = value
            case facts.LightOn(color, on):
                lights[color] = on
            case facts.Hold(block):
                held = block
                location[held] = "robot"
                stacked.pop(held, None)
                rooms_valid = False
            case facts.Put(surface):
                location[held] = surface
                held = None
            case facts.Stack():
                base = stack_base(state)
                location[held] = "block"
                stacked[held] = base
                held = None
                rooms_valid = False
            case facts.Unstack():
                top = stack_top(state)
                del stacked[top]
                location[top] = "table"
                rooms_valid = False
            case facts.Moved():
                rooms_valid = False
            case _:
                raise TypeError(f"{effect!r} is not an effect")
    room = state.room if rooms_valid else {b: {1: False, -1: False} for b in layout.BLOCKS}
    return SymbolicState(drawer_open, slider_left, lights, location, stacked, held, room)


def symbolic_from_layout(scene: layout.SceneLayout) -> SymbolicState:
    """The symbolic state a layout will have once applied (no simulation needed)."""
    location = {b: scene.surfaces.get(b, "table") for b in layout.BLOCKS}
    stacked = {}
    if scene.held:
        location[scene.held] = "robot"
    if scene.stack:
        location[scene.stack[0]] = "block"
        stacked[scene.stack[0]] = scene.stack[1]
    pos = {b: np.array(p[:3]) for b, p in scene.blocks.items()}
    return _state(scene.drawer, scene.slider, scene.lights, location, stacked, scene.held, pos)
