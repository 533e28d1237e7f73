import numpy as np
import pytest

from hulc2_app.sim import layout
from hulc2_app.tasks.symbolic import snapshot, symbolic, symbolic_from_layout


def test_sampled_layouts_keep_blocks_apart_and_on_their_surfaces():
    rng = np.random.default_rng(0)
    for _ in range(200):
        scene = layout.sample_layout(rng)
        xy = np.array([p[:2] for p in scene.blocks.values()])
        gaps = [np.linalg.norm(a - b) for i, a in enumerate(xy) for b in xy[i + 1:]]
        assert min(gaps) >= layout.MIN_BLOCK_GAP - 1e-9
        for block, surface in scene.surfaces.items():
            counted = list(scene.surfaces.values()).count(surface)
            assert counted <= layout.REGIONS[surface].max_blocks, (block, surface)
        if not scene.drawer > 0.11:
            assert "drawer" not in scene.surfaces.values()


def test_symbolic_state_of_a_layout_matches_the_simulated_scene(physics_env):
    rng = np.random.default_rng(1)
    for kwargs in ({}, {"held": "pink"}, {"stack": ("red", "blue")}, {"drawer_open": True,
                                                                     "placements": {"blue": "drawer"}}):
        scene = layout.sample_layout(rng, **kwargs)
        physics_env.reset(scene=scene)
        simulated = symbolic(snapshot(physics_env))
        planned = symbolic_from_layout(scene)
        assert simulated.location == planned.location
        assert simulated.held == planned.held and simulated.stacked_on == planned.stacked_on
        assert simulated.drawer_open == planned.drawer_open and simulated.lights == planned.lights


def test_impossible_pins_fail_clearly():
    with pytest.raises(RuntimeError, match="relax"):
        layout.sample_layout(np.random.default_rng(0), placements={b: "container" for b in layout.BLOCKS})
