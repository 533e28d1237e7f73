"""The oracle: did a task happen between the start of a subtask and now? (CALVIN-style predicates.)

Every predicate compares two Snapshots; thresholds come from config.OracleConfig, in one place.
"""

from __future__ import annotations

import numpy as np

from hulc2_app.config import ORACLE, OracleConfig
from hulc2_app.sim import layout
from hulc2_app.sim.rotations import mat_to_euler
from hulc2_app.tasks.catalog import CATALOG, Task
from hulc2_app.tasks.symbolic import Snapshot, block_location


def _rests_on_something(snap: Snapshot, block: str) -> bool:
    """Supported by a surface or a block, and not touched by the robot."""
    return bool(snap.supports(block)) and not snap.touches_robot(block)


def _only_robot(snap: Snapshot, block: str) -> bool:
    return not snap.supports(block) and snap.touches_robot(block)


def _touches_block(snap: Snapshot, block: str) -> bool:
    return any(label.startswith("block:") for label in snap.touching[block])


def _lift(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    block, surface = task.param("block"), task.param("surface")
    rise = now.block_pos[block][2] - start.block_pos[block][2]
    need = cfg.lift_height_slider if surface == "slider" else cfg.lift_height
    return block_location(start, block) == surface and rise > need and _only_robot(now, block)


def _place(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    block = start.held()
    return (
        block is not None
        and _only_robot(start, block)
        and not now.touches_robot(block)
        and task.param("surface") in now.supports(block)
        and now.block_speed[block] < cfg.resting_speed * 4
    )


def _stack(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    for block in layout.BLOCKS:
        supports = now.supports(block)
        if (
            not _touches_block(start, block)
            and supports
            and all(s.startswith("block:") for s in supports)
            and not now.touches_robot(block)
            and now.block_speed[block] < cfg.resting_speed
        ):
            return True
    return False


def _unstack(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    return any(
        any(s.startswith("block:") for s in start.supports(block)) and not _touches_block(now, block)
        for block in layout.BLOCKS
    )


def _rotate(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    block, direction = task.param("block"), task.param("direction")
    relative = now.block_rot[block] @ start.block_rot[block].T
    roll, pitch, yaw = np.degrees(mat_to_euler(relative))
    moved = np.linalg.norm(now.block_pos[block] - start.block_pos[block])
    return (
        direction * yaw > cfg.rotate_yaw_deg
        and abs(roll) < cfg.rotate_tilt_deg
        and abs(pitch) < cfg.rotate_tilt_deg
        and moved <= cfg.rotate_max_displacement
        and _rests_on_something(now, block)
    )


def _push(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    block, direction = task.param("block"), task.param("direction")
    dy = now.block_pos[block][1] - start.block_pos[block][1]
    return (
        direction * dy > cfg.push_displacement
        and _rests_on_something(start, block)
        and _rests_on_something(now, block)
    )


def _drawer(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    change = now.drawer - start.drawer
    return change > cfg.drawer_delta if task.param("opening") else -change > cfg.drawer_delta


def _slider(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    return task.param("direction") * (now.slider - start.slider) > cfg.slider_delta


def _light(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig) -> bool:
    color, on = task.param("color"), task.param("on")
    return start.lights[color] != on and now.lights[color] == on


_PREDICATES = {
    "lift": _lift, "place": _place, "stack": _stack, "unstack": _unstack, "rotate": _rotate,
    "push": _push, "drawer": _drawer, "slider": _slider, "light": _light,
}


def task_done(task: Task, start: Snapshot, now: Snapshot, cfg: OracleConfig = ORACLE) -> bool:
    """Whether the task was accomplished between the two snapshots."""
    return _PREDICATES[task.kind](task, start, now, cfg)


def detect(start: Snapshot, now: Snapshot, cfg: OracleConfig = ORACLE) -> list[str]:
    """Names of every catalog task accomplished between the two snapshots."""
    return [t.name for t in CATALOG if task_done(t, start, now, cfg)]
