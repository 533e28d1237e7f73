"""Where things can be on the play table: named surfaces, their free regions, and seeded scene sampling.

Everything here is plain data about scenes/playtable.xml; keep the two in step. The oracle and the
symbolic state recognise surfaces by their geoms, the skills and the samplers place blocks in regions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BLOCKS = ("red", "blue", "pink")
LIGHTS = ("red", "green", "blue")
SURFACES = ("table", "drawer", "drawer_top", "slider", "container")
# Half extents of the blocks (x, y, z), matching the MJCF; every block is 4 cm across its y axis,
# which is the side the gripper closes on.
BLOCK_HALF = {"red": (0.028, 0.02, 0.02), "blue": (0.02, 0.02, 0.02), "pink": (0.04, 0.02, 0.02)}

# Geoms that make up each surface: a block touching any of them rests on that surface.
SURFACE_GEOMS = {
    "table": ("table",),
    "drawer": ("drawer", "drawer_wall_left", "drawer_wall_right", "drawer_wall_back", "drawer_front"),
    "drawer_top": ("drawer_top",),
    "slider": ("slider", "slider_lip_back", "slider_lip_left", "slider_lip_right"),
    "container": ("container", "container_wall_front", "container_wall_back", "container_wall_left",
                  "container_wall_right"),
}

DRAWER_RANGE = (0.0, 0.22)
SLIDER_RANGE = (0.0, 0.28)
DRAWER_HANDLE = np.array([0.545 - 0.178, -0.33, 0.075])  # closed
SLIDER_KNOB = np.array([0.62, 0.0, 0.09])  # door at 0
BUTTONS = {"red": np.array([0.40, 0.37]), "green": np.array([0.48, 0.37]), "blue": np.array([0.56, 0.37])}
BUTTON_TOP_Z = 0.036
BUTTON_TRAVEL = 0.02


@dataclass(frozen=True)
class Region:
    """An axis-aligned rectangle of block centres on a surface, and the height of its top."""

    low: tuple[float, float]
    high: tuple[float, float]
    top_z: float
    max_blocks: int
    yaw_range: float = np.pi  # half-range of block yaw allowed here
    moves_with_drawer: bool = False

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.low, self.high)


REGIONS = {
    "table": Region((0.41, -0.07), (0.51, 0.22), 0.0, 3),
    # Drawer region as it is when the drawer is fully open (moves_with_drawer shifts it).
    # In the drawer and on the shelf the hand must keep its long side along y (cabinet and door
    # are close in x), so blocks there lie roughly along x.
    "drawer": Region((0.285, -0.35), (0.33, -0.31), 0.01, 1, yaw_range=0.3, moves_with_drawer=True),
    "drawer_top": Region((0.49, -0.37), (0.58, -0.29), 0.10, 1),
    "slider": Region((0.685, 0.0), (0.69, 0.22), 0.06, 2, yaw_range=0.25),
    "container": Region((0.255, 0.155), (0.285, 0.185), 0.01, 1),
}
MIN_BLOCK_GAP = 0.10  # centre distance between blocks placed on one surface
# Where a block may be pushed to: the free part of the table (block centres).
PUSH_AREA = ((0.40, -0.09), (0.52, 0.29))


def region_offset(surface: str, drawer_q: float) -> np.ndarray:
    """Shift of a region's rectangle for the current drawer opening (zero for fixed surfaces)."""
    if REGIONS[surface].moves_with_drawer:
        return np.array([DRAWER_RANGE[1] - drawer_q, 0.0])
    return np.zeros(2)


@dataclass
class SceneLayout:
    """A complete description of a scene to reset to: articulations, lights, block poses, robot."""

    drawer: float = 0.0
    slider: float = 0.0
    lights: dict[str, bool] = field(default_factory=lambda: dict.fromkeys(LIGHTS, False))
    # block -> (x, y, z, yaw) of its centre
    blocks: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    held: str | None = None  # block placed in the closed gripper instead of on a surface
    surfaces: dict[str, str] = field(default_factory=dict)  # block -> surface it was placed on
    stack: tuple[str, str] | None = None  # (top, bottom)
    held_pose: tuple[float, float, float, float] = (0.45, 0.05, 0.18, 0.3)  # TCP x, y, z, yaw when held


def _articulation(rng: np.random.Generator, low_high: tuple[float, float], high_side: bool) -> float:
    lo, hi = low_high
    return float(rng.uniform(hi - 0.02, hi) if high_side else rng.uniform(lo, lo + 0.02))


def sample_layout(
    rng: np.random.Generator,
    *,
    drawer_open: bool | None = None,
    slider_left: bool | None = None,
    lights: dict[str, bool] | None = None,
    placements: dict[str, str] | None = None,
    stack: tuple[str, str] | None = None,
    held: str | None = None,
    surface_weights: dict[str, float] | None = None,
    max_tries: int = 200,
) -> SceneLayout:
    """A random scene; keyword arguments pin parts of it (for a task's start state).

    placements maps blocks to surfaces; stack=(top, bottom) puts top on bottom on the table;
    held puts a block in the gripper. Unpinned blocks go to surfaces drawn by surface_weights.
    """
    if drawer_open is None:
        drawer_open = bool(rng.random() < 0.5)
    if slider_left is None:
        slider_left = bool(rng.random() < 0.5)
    weights = surface_weights or {"table": 0.6, "drawer": 0.1, "drawer_top": 0.1, "slider": 0.1, "container": 0.1}
    layout = SceneLayout(
        drawer=_articulation(rng, DRAWER_RANGE, drawer_open),
        slider=_articulation(rng, SLIDER_RANGE, slider_left),
        lights=dict(lights) if lights else {c: bool(rng.random() < 0.5) for c in LIGHTS},
        held=held,
        stack=stack,
        held_pose=tuple(float(v) for v in rng.uniform((0.38, -0.05, 0.15, -0.4), (0.50, 0.20, 0.25, 1.2))),
    )
    pinned = dict(placements or {})
    if stack:
        pinned.setdefault(stack[1], "table")
    for _ in range(max_tries):
        blocks: dict[str, tuple[float, float, float, float]] = {}
        surfaces: dict[str, str] = {}
        ok = True
        order = sorted(BLOCKS, key=lambda b: b not in pinned)  # pinned first: they must fit
        for block in order:
            if block == held or (stack and block == stack[0]):
                continue
            surface = pinned.get(block) or _draw_surface(rng, weights, drawer_open)
            pose = _place(rng, block, surface, layout.drawer, blocks, list(surfaces.values()).count(surface))
            if pose is None:
                ok = False
                break
            blocks[block] = pose
            surfaces[block] = surface
        if ok:
            if stack:
                x, y, z, yaw = blocks[stack[1]]
                top_z = z + BLOCK_HALF[stack[1]][2] + BLOCK_HALF[stack[0]][2] + 0.001
                blocks[stack[0]] = (x, y, top_z, yaw + rng.uniform(-0.2, 0.2))
            layout.blocks = blocks
            layout.surfaces = surfaces
            return layout
    raise RuntimeError("could not place the blocks without overlap; relax the placement constraints")


def _draw_surface(rng: np.random.Generator, weights: dict[str, float], drawer_open: bool) -> str:
    names = [s for s in weights if s != "drawer" or drawer_open]
    p = np.array([weights[s] for s in names])
    return str(rng.choice(names, p=p / p.sum()))


def _place(
    rng: np.random.Generator, block: str, surface: str, drawer_q: float,
    placed: dict[str, tuple[float, float, float, float]], already_there: int,
) -> tuple[float, float, float, float] | None:
    region = REGIONS[surface]
    if already_there >= region.max_blocks:
        return None
    for _ in range(50):
        xy = region.sample(rng) + region_offset(surface, drawer_q)
        if all(np.hypot(xy[0] - o[0], xy[1] - o[1]) >= MIN_BLOCK_GAP for o in placed.values()):
            yaw = float(rng.uniform(-region.yaw_range, region.yaw_range))
            return (float(xy[0]), float(xy[1]), region.top_z + BLOCK_HALF[block][2] + 0.001, yaw)
    return None
