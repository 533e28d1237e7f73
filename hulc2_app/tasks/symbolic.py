"""The scene as tasks see it: a snapshot of the physical state and the symbolic state derived from it.

A Snapshot holds what the oracle compares (poses, articulations, lights, who touches whom); the
SymbolicState is what preconditions, the chain sampler and the planner reason over.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from hulc2_app.config import ORACLE
from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.scene import ROBOT_PREFIX

PUSH_CLEARANCE = 0.16  # m of free table a push needs in its direction
PUSH_WIDTH = 0.07  # half-width of the corridor a pushed block sweeps


@functools.cache
def _geom_labels(model_id: int, model: mujoco.MjModel) -> np.ndarray:
    """Label per geom id: 'robot', 'pad', 'block:<b>', '<surface>', or ''."""
    del model_id  # only the cache key
    labels = np.full(model.ngeom, "", dtype=object)
    for g in range(model.ngeom):
        name = model.geom(g).name
        body = model.body(model.geom_bodyid[g]).name
        if body.startswith(ROBOT_PREFIX):
            labels[g] = "pad" if name.startswith(f"{ROBOT_PREFIX}pad_") else "robot"
        elif body.startswith("block_"):
            labels[g] = f"block:{body[len('block_'):]}"
        else:
            for surface, geoms in layout.SURFACE_GEOMS.items():
                if name in geoms:
                    labels[g] = surface
            if name == "floor":
                labels[g] = "floor"
            elif not labels[g]:
                labels[g] = "furniture"
    return labels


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


def fingers_in_contact(env: PlayTableEnv) -> bool:
    """Whether a finger pad touches anything that is not the robot (a block, a handle, a button...)."""
    labels = _geom_labels(id(env.model), env.model)
    for g1, g2 in env.data.contact.geom[: env.data.ncon]:
        l1, l2 = labels[g1], labels[g2]
        if (l1 == "pad" and l2 not in ("pad", "robot")) or (l2 == "pad" and l1 not in ("pad", "robot")):
            return True
    return False


def snapshot(env: PlayTableEnv) -> Snapshot:
    """Read a Snapshot off the environment's current MuJoCo state."""
    model, data = env.model, env.data
    labels = _geom_labels(id(model), model)
    touching: dict[str, set[str]] = {b: set() for b in layout.BLOCKS}
    pads = dict.fromkeys(layout.BLOCKS, 0)
    geoms = data.contact.geom[: data.ncon]
    for g1, g2 in geoms:
        l1, l2 = labels[g1], labels[g2]
        for a, b in ((l1, l2), (l2, l1)):
            if a.startswith("block:"):
                block = a[len("block:"):]
                touching[block].add(b)
                if b == "pad":
                    pads[block] += 1
    poses = {b: env.block_pose(b) for b in layout.BLOCKS}
    return Snapshot(
        drawer=env.drawer(),
        slider=env.slider(),
        lights=env.lights(),
        block_pos={b: p for b, (p, _) in poses.items()},
        block_rot={b: r for b, (_, r) in poses.items()},
        block_speed={b: env.block_speed(b) for b in layout.BLOCKS},
        touching={b: frozenset(t) for b, t in touching.items()},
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
def holds(state: SymbolicState, req: tuple) -> bool:
    """Whether one precondition of the catalog (tasks/catalog.py) holds in the state."""
    key, *args = req
    if key == "hand_free":
        return state.held is None
    if key == "holding":
        return state.held is not None
    if key in ("drawer_open", "slider_left"):
        return getattr(state, key) == args[0]
    if key == "light":
        return state.lights[args[0]] == args[1]
    if key == "at":
        return state.location[args[0]] == args[1]
    if key == "clear":
        return state.clear(args[0])
    if key == "room":
        return state.room[args[0]][args[1]]
    if key == "surface_free":
        return len(state.blocks_on(args[0])) < layout.REGIONS[args[0]].max_blocks
    if key == "stack_base":
        return any(b != state.held and state.location[b] == "table" and state.clear(b) for b in layout.BLOCKS)
    if key == "stacked":
        return bool(state.stacked_on)
    raise ValueError(f"unknown precondition {req!r}")


def satisfied(state: SymbolicState, requires: tuple[tuple, ...]) -> bool:
    return all(holds(state, r) for r in requires)


def apply_effects(state: SymbolicState, effects: tuple[tuple, ...]) -> SymbolicState:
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
    for key, *args in effects:
        if key == "drawer_open":
            drawer_open = args[0]
        elif key == "slider_left":
            slider_left = args[0]
        elif key == "light":
            lights[args[0]] = args[1]
        elif key == "hold":
            held = args[0]
            location[held] = "robot"
            stacked.pop(held, None)
            rooms_valid = False
        elif key == "put":
            location[held] = args[0]
            held = None
        elif key == "stack":
            base = next(b for b in layout.BLOCKS if b != held and location[b] == "table" and b not in stacked.values())
            location[held] = "block"
            stacked[held] = base
            held = None
            rooms_valid = False
        elif key == "unstack":
            top = next(iter(stacked))
            del stacked[top]
            location[top] = "table"
            rooms_valid = False
        elif key == "moved":
            rooms_valid = False
        else:
            raise ValueError(f"unknown effect {key!r}")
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
