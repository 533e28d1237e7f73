"""Scripted skills: one waypoint expert per kind of task, computed from the live scene.

Every skill starts by rising to a safe height from wherever the robot is, so skills chain without
resets. Noise (play) jitters the waypoints a few millimetres; it never moves a grasp off its block.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim import layout
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.sim.rotations import wrap_angle, yaw_of
from hulc2_app.tasks.catalog import Task
from hulc2_app.tasks.symbolic import snapshot, stack_base, stack_top, symbolic
from hulc2_app.tasks.waypoints import YAW_HIGH, YAW_LOW, YAW_PREFERRED, Waypoint, unwrap_yaw

SAFE_Z = 0.22  # transit height: a held block clears the door knob and the cabinet
RELEASE_CLEARANCE = 0.012  # m between a lowered block and its support when the gripper opens
HOVER = 0.05  # m above the release height where placing hands over (the HULC++ approach offset's height)
OPEN, CLOSED = 1.0, -1.0

# A task kind's skill: called with the env, the task's params as keywords, then noise and rng.
Skill = Callable[..., Iterator[Waypoint]]


@dataclass(frozen=True)
class RegisteredSkill:
    """A task kind's entry in SKILLS."""

    function: Skill
    holding: bool  # it works on the block in the hand (place, stack); any other skill needs a free hand


SKILLS: dict[str, RegisteredSkill] = {}


class SkillError(Hulc2Error, RuntimeError):
    """The skill cannot run in this state (its task's preconditions do not hold)."""


def skill(kind: str, holding: bool = False) -> Callable[[Skill], Skill]:
    """Register the decorated function as the skill of a task kind (its keywords are the kind's params)."""

    def register(function: Skill) -> Skill:
        SKILLS[kind] = RegisteredSkill(function, holding)
        return function

    return register


def _hand_yaw(env: PlayTableEnv) -> float:
    return unwrap_yaw(yaw_of(env.target_pose()[1]))


def _grasp_yaws(block_yaw: float) -> list[float]:
    """Hand yaws that close the fingers across the block's 4 cm side, best first."""
    options = [wrap_angle(block_yaw) + k * np.pi for k in (-2, -1, 0, 1, 2, 3)]
    options = [y for y in options if YAW_LOW <= y <= YAW_HIGH]
    return sorted(options, key=lambda y: abs(y - YAW_PREFERRED))


def _jitter(rng: np.random.Generator | None, scale: float) -> np.ndarray:
    if rng is None or scale <= 0:
        return np.zeros(3)
    return np.append(rng.normal(0.0, scale, 2), 0.0)


def rise(env: PlayTableEnv) -> Iterator[Waypoint]:
    """Straight up to the safe height from wherever the TCP is, the gripper kept as it is.

    A task may end the moment the oracle sees it done (rollouts), with the open hand still around the
    block it let go of: closing it there would grasp or knock that block, so skills change the gripper
    only up here.
    """
    tcp = env.tcp_pose()[0]
    if tcp[2] < SAFE_Z - 0.03:
        yield Waypoint([tcp[0], tcp[1], SAFE_Z], _clamp_yaw(_hand_yaw(env)), env.gripper_command, tolerance=0.03)


def _clamp_yaw(yaw: float) -> float:
    return float(np.clip(unwrap_yaw(yaw), YAW_LOW, YAW_HIGH))


def pick(env: PlayTableEnv, block: str, noise: float = 0.0, rng: np.random.Generator | None = None,
         lift: float = 0.12, yaw: float | None = None) -> Iterator[Waypoint]:
    """Grasp a block across its 4 cm side and lift it; the approach ends 6 cm above it."""
    yield from rise(env)
    pos, rot = env.block_pose(block)
    grasp_yaw = _grasp_yaws(yaw_of(rot))[0] if yaw is None else yaw
    above = pos + _jitter(rng, noise)
    above[2] = SAFE_Z
    yield Waypoint(above, grasp_yaw, OPEN, tolerance=0.02)
    pos, rot = env.block_pose(block)  # it may have been nudged; aim at where it is now
    yield Waypoint([pos[0], pos[1], pos[2] + 0.06], grasp_yaw, OPEN, tolerance=0.008, handover=True)
    yield Waypoint([pos[0], pos[1], pos[2] - 0.004], grasp_yaw, OPEN, tolerance=0.006, speed=0.35)
    yield Waypoint([pos[0], pos[1], pos[2] - 0.004], grasp_yaw, CLOSED, wait=7)
    yield Waypoint([pos[0], pos[1], pos[2] + lift], grasp_yaw, CLOSED, tolerance=0.015, speed=0.4)


@skill("lift")
def lift_block(env: PlayTableEnv, block: str, surface: str, noise: float = 0.0,
         rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Pick the block up from where it rests; higher from the shelf, whose oracle asks for more."""
    return pick(env, block, noise, rng, lift=0.14 if surface == "slider" else 0.12)


def held_block(env: PlayTableEnv) -> str:
    block = snapshot(env).held()
    if block is None:
        raise SkillError("this skill needs a block in the gripper, and none is held")
    return block


def free_spot(env: PlayTableEnv, surface: str, block: str, rng: np.random.Generator | None = None) -> np.ndarray:
    """A point on the surface at least MIN_BLOCK_GAP from every other block (its region's centre first)."""
    region = layout.REGIONS[surface]
    offset = layout.region_offset(surface, env.drawer())
    others = [env.block_pose(b)[0][:2] for b in layout.BLOCKS if b != block]
    lo, hi = np.array(region.low) + offset, np.array(region.high) + offset
    centre = (lo + hi) / 2
    candidates = [centre] + [np.array([x, y]) for x in np.linspace(lo[0], hi[0], 4) for y in np.linspace(lo[1], hi[1], 7)]
    candidates.sort(key=lambda c: np.linalg.norm(c - centre))
    if rng is not None:
        rng.shuffle(candidates)
    for c in candidates:
        if all(np.linalg.norm(c - o) >= layout.MIN_BLOCK_GAP for o in others):
            return np.array([c[0], c[1], region.top_z])
    raise SkillError(f"no free spot left on the {surface}")


def put_down(env: PlayTableEnv, block: str, target_xy: np.ndarray, support_z: float, yaw: float,
             handover: bool = False) -> Iterator[Waypoint]:
    """Carry the held block over a point, lower it onto a support at support_z, release, rise.

    handover: the task is the putting down (place, stack), so its approach ends HOVER above the release
    height, on the way down; setting a block down before another task has no handover of its own.
    """
    half_z = layout.BLOCK_HALF[block][2]
    yield Waypoint([target_xy[0], target_xy[1], SAFE_Z], yaw, CLOSED, tolerance=0.02)
    if handover:
        hover = support_z + half_z + RELEASE_CLEARANCE + HOVER
        yield Waypoint([target_xy[0], target_xy[1], hover], yaw, CLOSED, tolerance=0.01, speed=0.35, handover=True)
    yield Waypoint([target_xy[0], target_xy[1], support_z + half_z + RELEASE_CLEARANCE], yaw, CLOSED, tolerance=0.008, speed=0.35)
    yield Waypoint([target_xy[0], target_xy[1], support_z + half_z + RELEASE_CLEARANCE], yaw, OPEN, wait=5)
    yield Waypoint([target_xy[0], target_xy[1], support_z + half_z + 0.10], yaw, OPEN, tolerance=0.02)


def set_down(env: PlayTableEnv, block: str, rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Put the held block down on a free spot of the table (play when stuck, a skill that needs a free hand)."""
    spot = free_spot(env, "table", block, rng)
    yield from put_down(env, block, spot[:2], spot[2], unwrap_yaw(0.0))


def release_at(env: PlayTableEnv, point: np.ndarray, yaw: float) -> Iterator[Waypoint]:
    """Carry the held block to a given release point (an affordance model's) and let go there: the place
    skill's motion with the point instead of a free spot, lowered until the point or contact."""
    block = held_block(env)
    yield from rise(env)
    support_z = float(point[2]) - layout.BLOCK_HALF[block][2] - RELEASE_CLEARANCE
    yield from put_down(env, block, np.asarray(point[:2], dtype=float), support_z, _clamp_yaw(yaw))


@skill("place", holding=True)
def place(env: PlayTableEnv, surface: str, noise: float = 0.0, rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Put the held block down on a free spot of the surface."""
    block = held_block(env)
    yield from rise(env)
    spot = free_spot(env, surface, block, rng)
    spot[:2] += _jitter(rng, noise)[:2]
    yaw = _hand_yaw(env)
    if layout.REGIONS[surface].yaw_range < np.pi / 2:  # keep the hand's long side along y there
        yaw = min(_grasp_yaws(0.0), key=lambda y: abs(y - yaw))
    yield from put_down(env, block, spot[:2], spot[2], _clamp_yaw(yaw), handover=True)


@skill("stack", holding=True)
def stack(env: PlayTableEnv, noise: float = 0.0, rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Put the held block on top of another block that stands on the table."""
    block = held_block(env)
    yield from rise(env)
    base = stack_base(symbolic(snapshot(env)))  # the block the task's effect names
    if base is None:
        raise SkillError("no block on the table to stack onto")
    base_pos, base_rot = env.block_pose(base)
    yaw = min(_grasp_yaws(yaw_of(base_rot)), key=lambda y: abs(wrap_angle(y - _hand_yaw(env))))
    top = base_pos[2] + layout.BLOCK_HALF[base][2]
    yield from put_down(env, block, base_pos[:2], top, yaw, handover=True)


@skill("unstack")
def unstack(env: PlayTableEnv, noise: float = 0.0, rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Take the top block off a stack and set it down on free table."""
    top = stack_top(symbolic(snapshot(env)))  # the block the task's effect names
    if top is None:
        raise SkillError("no stacked blocks to unstack")
    yield from pick(env, top, noise, rng, lift=0.10)
    spot = free_spot(env, "table", top, rng)
    yield from put_down(env, top, spot[:2], spot[2], _hand_yaw(env))


@skill("rotate")
def rotate(env: PlayTableEnv, block: str, direction: int, noise: float = 0.0,
           rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Grasp, lift a little, turn by 90 degrees (direction +1 = left/counter-clockwise), set down."""
    _, rot = env.block_pose(block)
    turn = direction * np.pi / 2
    options = [y for y in _grasp_yaws(yaw_of(rot)) if YAW_LOW <= y + turn <= YAW_HIGH]
    if not options:
        raise SkillError(f"cannot turn the {block} block further that way")
    yaw = min(options, key=lambda y: abs(y + turn / 2 - YAW_PREFERRED))
    yield from pick(env, block, noise, rng, lift=0.025, yaw=yaw)
    tcp = env.tcp_pose()[0]
    turned = yaw + turn
    yield Waypoint(tcp, turned, CLOSED, tolerance=0.01, speed=0.3, max_steps=40)
    yield Waypoint([tcp[0], tcp[1], tcp[2] - 0.018], turned, CLOSED, tolerance=0.006, speed=0.3)
    yield Waypoint([tcp[0], tcp[1], tcp[2] - 0.018], turned, OPEN, wait=4)
    yield Waypoint([tcp[0], tcp[1], SAFE_Z - 0.05], turned, OPEN, tolerance=0.02)


@skill("push")
def push(env: PlayTableEnv, block: str, direction: int, noise: float = 0.0,
         rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Push a block about 13 cm along y with the closed fingers (+1 = left)."""
    yield from rise(env)
    pos, rot = env.block_pose(block)
    yaw_b = yaw_of(rot)
    half = layout.BLOCK_HALF[block]
    reach = abs(half[0] * np.sin(yaw_b)) + abs(half[1] * np.cos(yaw_b))  # extent along y
    yaw = np.pi / 2  # fingers side by side across the push: the widest pusher
    start_y = pos[1] - direction * (reach + 0.035)
    end_y = pos[1] - direction * (reach + 0.011) + direction * 0.135
    z = 0.024
    yield Waypoint([pos[0], start_y, SAFE_Z], yaw, CLOSED, tolerance=0.02)
    yield Waypoint([pos[0], start_y, z], yaw, CLOSED, tolerance=0.008, handover=True)  # beside the block
    yield Waypoint([pos[0], end_y, z], yaw, CLOSED, tolerance=0.01, speed=0.35, max_steps=80)
    yield Waypoint([pos[0], end_y, 0.12], yaw, CLOSED, tolerance=0.02)


@skill("drawer")
def drawer(env: PlayTableEnv, opening: bool, noise: float = 0.0, rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Hook the closed fingers behind the handle and pull it open, or push it shut from the front."""
    yield from rise(env)
    handle = layout.DRAWER_HANDLE.copy()
    handle[0] -= env.drawer()
    yaw = 0.0
    if opening:
        x0 = handle[0] + 0.025
        x1 = layout.DRAWER_HANDLE[0] - 0.222 + 0.0175
    else:
        x0 = handle[0] - 0.035
        x1 = layout.DRAWER_HANDLE[0] - 0.0175 + 0.006
    y, z = handle[1] + _jitter(rng, noise)[1], handle[2]
    # Right above x0 before going down: a hand still on its way would come down on the handle.
    yield Waypoint([x0, y, SAFE_Z], yaw, CLOSED, tolerance=0.008)
    yield Waypoint([x0, y, z], yaw, CLOSED, tolerance=0.008, handover=True)  # at the handle
    yield Waypoint([x1, y, z], yaw, CLOSED, tolerance=0.01, speed=0.35, max_steps=80)
    back = x1 + (0.02 if opening else -0.03)
    yield Waypoint([back, y, z], yaw, CLOSED, tolerance=0.01)
    yield Waypoint([back, y, SAFE_Z - 0.04], yaw, CLOSED, tolerance=0.02)


@skill("slider")
def slider(env: PlayTableEnv, direction: int, noise: float = 0.0, rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Push the door's knob sideways (+1 = left, towards +y) with the closed fingers."""
    yield from rise(env)
    knob = layout.SLIDER_KNOB.copy()
    knob[1] += env.slider()
    goal = layout.SLIDER_RANGE[1] + 0.005 if direction > 0 else layout.SLIDER_RANGE[0] - 0.005
    yaw = np.pi / 2
    y0 = knob[1] - direction * 0.038
    y1 = layout.SLIDER_KNOB[1] + goal - direction * 0.0215
    z = knob[2] + 0.005
    x = knob[0] + _jitter(rng, noise / 2)[0]
    yield Waypoint([x, y0, SAFE_Z], yaw, CLOSED, tolerance=0.02)
    yield Waypoint([x, y0, z], yaw, CLOSED, tolerance=0.008, handover=True)  # beside the knob
    yield Waypoint([x, y1, z], yaw, CLOSED, tolerance=0.01, speed=0.35, max_steps=80)
    yield Waypoint([x, y1 - direction * 0.02, SAFE_Z - 0.04], yaw, CLOSED, tolerance=0.02)


@skill("light")
def press(env: PlayTableEnv, color: str, on: bool, noise: float = 0.0,
          rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """Press a light's button with the closed fingertips, once: a press toggles the light."""
    if env.lights()[color] == on:
        raise SkillError(f"the {color} light is already {'on' if on else 'off'}")
    yield from rise(env)
    x, y = layout.BUTTONS[color] + _jitter(rng, noise / 2)[:2]
    yaw = 0.0
    yield Waypoint([x, y, SAFE_Z - 0.05], yaw, CLOSED, tolerance=0.02)
    yield Waypoint([x, y, layout.BUTTON_TOP_Z + 0.03], yaw, CLOSED, tolerance=0.008, handover=True)
    yield Waypoint([x, y, layout.BUTTON_TOP_Z + 0.01 - 0.017], yaw, CLOSED, tolerance=0.004, speed=0.3, wait=2)
    yield Waypoint([x, y, 0.14], yaw, CLOSED, tolerance=0.02)


def idle(env: PlayTableEnv, rng: np.random.Generator, noise: float = 0.0) -> Iterator[Waypoint]:
    """Wander to a random free-air pose and pause: the idle motion of play."""
    yield from rise(env)
    gripper = env.gripper_command
    for _ in range(int(rng.integers(1, 3))):
        pos = rng.uniform([0.3, -0.2, 0.2], [0.55, 0.25, 0.32])
        yaw = _clamp_yaw(_hand_yaw(env) + rng.uniform(-0.5, 0.5))
        yield Waypoint(pos, yaw, gripper, tolerance=0.03, speed=float(rng.uniform(0.3, 0.7)),
                       wait=int(rng.integers(0, 8)))


def for_task(task: Task, env: PlayTableEnv, noise: float = 0.0,
             rng: np.random.Generator | None = None) -> Iterator[Waypoint]:
    """The scripted expert's waypoints for a catalog task, from the current scene.

    A block still in the hand when the skill needs a free one (a rollout ended as soon as an unstacked
    block came free) is set down on the table first.
    """
    try:
        entry = SKILLS[task.kind]
    except KeyError:
        raise SkillError(f"no scripted skill for task kind {task.kind!r}") from None
    waypoints = entry.function(env, **dict(task.params), noise=noise, rng=rng)
    held = snapshot(env).held()
    if held is not None and not entry.holding:
        return itertools.chain(set_down(env, held, rng), waypoints)
    return waypoints
