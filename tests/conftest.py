import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402

from hulc2_app.config import SimConfig  # noqa: E402
from hulc2_app.sim.env import PlayTableEnv  # noqa: E402


@pytest.fixture(scope="session")
def physics_env() -> PlayTableEnv:
    """An environment without cameras, for fast task-level tests (reset it before use)."""
    return PlayTableEnv(SimConfig(render=False))


@pytest.fixture(scope="session")
def render_env() -> PlayTableEnv:
    """An environment that renders both cameras."""
    env = PlayTableEnv(SimConfig())
    yield env
    env.close()
