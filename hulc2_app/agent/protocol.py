"""The agent kinds the app builds (agent/hulc2.py make_agent) and the models each acts with; what an agent is
(the Agent protocol, AgentGaveUp) and how an episode runs are tasks/episode.py's."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the env (and so an episode) imports MuJoCo; the kinds are read by modules that need neither
    from hulc2_app.sim.env import PlayTableEnv
    from hulc2_app.tasks.episode import Agent


KINDS = ("hulc2", "hulc", "expert", "approach")  # the agents agent/hulc2.py make_agent builds
# the trained models each kind acts with, by model kind (make_agent's affordance= and policy=)
CHECKPOINTS: dict[str, tuple[str, ...]] = {"hulc2": ("affordance", "policy"), "hulc": ("policy",), "expert": (),
                                           "approach": ("affordance",)}
# make(env, seed): a fresh agent on env for one rollout or chain, seeded (its own draws repeat with the seed)
AgentFactory = Callable[["PlayTableEnv", int], "Agent"]
