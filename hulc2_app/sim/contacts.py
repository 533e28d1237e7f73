"""Who touches whom: MuJoCo contacts labelled by what the tasks care about.

Each geom is labelled once per model ('robot', 'pad' for a finger pad, 'block:<b>', a named surface,
'floor' or 'furniture'); the oracle's snapshot and the affordance labels read contacts through it.
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.scene import ROBOT_PREFIX


@functools.cache
def _labels(model_id: int, model: mujoco.MjModel) -> np.ndarray:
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


def geom_labels(model: mujoco.MjModel) -> np.ndarray:
    """Label per geom id: 'robot', 'pad', 'block:<b>', '<surface>', 'floor' or 'furniture'."""
    return _labels(id(model), model)


def labelled_contacts(env: PlayTableEnv) -> list[tuple[str, str]]:
    """The labels of both sides of every active contact."""
    labels = geom_labels(env.model)
    return [(labels[g1], labels[g2]) for g1, g2 in env.data.contact.geom[: env.data.ncon]]


def fingers_in_contact(env: PlayTableEnv) -> bool:
    """Whether a finger pad touches anything that is not the robot (a block, a handle, a button...)."""
    return any((a == "pad" and b not in ("pad", "robot")) or (b == "pad" and a not in ("pad", "robot"))
               for a, b in labelled_contacts(env))


def block_contacts(env: PlayTableEnv) -> tuple[dict[str, frozenset[str]], dict[str, int]]:
    """Per block: the labels of what it touches, and how many finger pads touch it."""
    touching: dict[str, set[str]] = {b: set() for b in layout.BLOCKS}
    pads = dict.fromkeys(layout.BLOCKS, 0)
    for l1, l2 in labelled_contacts(env):
        for a, b in ((l1, l2), (l2, l1)):
            if a.startswith("block:"):
                block = a[len("block:"):]
                touching[block].add(b)
                if b == "pad":
                    pads[block] += 1
    return {b: frozenset(t) for b, t in touching.items()}, pads
