"""What anything that acts on the play table implements: the scripted expert today, learned agents later.

An agent is reset with an instruction (and the task, which only the scripted expert may use) and then
asked for one rel action per observation. When it has nothing left to do it raises AgentGaveUp; the
rollout, not the agent, decides success, by asking the oracle after every step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import numpy as np

from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.observation import Observation
from hulc2_app.tasks.catalog import Task

if TYPE_CHECKING:  # the env imports MuJoCo; the protocol is read by modules that need neither
    from hulc2_app.sim.env import PlayTableEnv


class AgentGaveUp(Hulc2Error):
    """Raised by Agent.act when the agent has no further action for its instruction (the message says why)."""


class Agent(Protocol):
    """Acts on the play table towards an instruction, one 7-D rel action in [-1, 1] per observation."""

    def reset(self, instruction: str, obs: Observation, task: Task | None = None) -> None:
        """Start on a new instruction from the current observation (task: for agents that need it)."""
        ...

    def act(self, obs: Observation) -> np.ndarray:
        """The next rel action; raises AgentGaveUp when there is none, Hulc2Error when it cannot act."""
        ...

    @property
    def phase(self) -> str:
        """What drives the arm now, for the status line and the results ("scripted", "learned", ...)."""
        ...

    def info(self) -> dict:
        """A few JSON-friendly facts about the agent's current state, for display."""
        ...


KINDS = ("hulc2", "hulc", "expert", "approach")  # the agents agent/hulc2.py make_agent builds
# the trained models each kind acts with, by model kind (make_agent's affordance= and policy=)
CHECKPOINTS: dict[str, tuple[str, ...]] = {"hulc2": ("affordance", "policy"), "hulc": ("policy",), "expert": (),
                                           "approach": ("affordance",)}
# make(env, seed): a fresh agent on env for one rollout or chain, seeded (its own draws repeat with the seed)
AgentFactory = Callable[["PlayTableEnv", int], Agent]
