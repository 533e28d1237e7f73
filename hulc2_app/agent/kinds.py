"""The agent kinds, one registry: what each acts with and how it is built, from which the CLI (`eval --agent`,
`plan --agent`), the Agent tab and the benchmark take their names, checkpoints and help.

Adding a kind is one entry in AGENT_KINDS (and its agent class, wherever it belongs): its name, a line of help,
the model kinds whose checkpoints it needs ("affordance", "policy"), and make(env, seed, loaded) building a fresh
agent from what agent_factory loaded once. For example, a kind that presses on with the policy from wherever the
affordance model points, without the approach, would be
`AgentKind("point", "...", ("affordance", "policy"), lambda env, seed, loaded: PointAgent(loaded.predictor,
loaded.policy(seed)))`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.agent.hulc2 import ApproachAgent, Hulc2Agent, Hulc2Config, Predictor
from hulc2_app.errors import Hulc2Error
from hulc2_app.sim.env import PlayTableEnv
from hulc2_app.tasks.episode import Agent
from hulc2_app.tasks.expert import ExpertAgent

# make(env, seed): a fresh agent on env for one rollout or chain, seeded (its own draws repeat with the seed)
AgentFactory = Callable[[PlayTableEnv, int], Agent]


class AgentKindError(Hulc2Error, ValueError):
    """An agent that cannot be built as asked (unknown kind, a checkpoint missing); the message says why."""


@dataclass(frozen=True)
class Loaded:
    """What a kind's checkpoints were loaded into, once, shared by every agent made from them."""

    predictor: Predictor | None = None  # the affordance model
    policy: Callable[[int], Agent] | None = None  # seed -> a policy agent (one sentence encoder shared)
    config: Hulc2Config = Hulc2Config()


@dataclass(frozen=True)
class AgentKind:
    """One kind of agent: its name, what it is in a line, the model kinds it acts with, how one is made."""

    name: str
    help: str
    checkpoints: tuple[str, ...]  # model kinds ("affordance", "policy") whose checkpoint it needs
    make: Callable[[PlayTableEnv, int, Loaded], Agent]

    @property
    def sees(self) -> bool:
        """Whether it reads the cameras (its models do; the scripted expert reads the scene), so its env renders."""
        return bool(self.checkpoints)

    @property
    def points(self) -> bool:
        """Whether it predicts an affordance first (its failures are judged against the expert's interaction)."""
        return "affordance" in self.checkpoints


AGENT_KINDS: dict[str, AgentKind] = {kind.name: kind for kind in (
    AgentKind("hulc2", "affordance + model-based approach + policy (HULC++)", ("affordance", "policy"),
              lambda env, seed, loaded: Hulc2Agent(env, loaded.predictor, loaded.policy(seed), loaded.config)),
    AgentKind("hulc", "the policy alone", ("policy",), lambda env, seed, loaded: loaded.policy(seed)),
    AgentKind("expert", "the scripted skills (the ceiling)", (),
              lambda env, seed, loaded: ExpertAgent(env, rng=np.random.default_rng(seed))),
    AgentKind("approach", "the model-based approach alone", ("affordance",),
              lambda env, seed, loaded: ApproachAgent(env, loaded.predictor, loaded.config)),
)}


def kinds_help() -> str:
    """Every kind and its line, for a command's --agent help."""
    return "; ".join(f"{kind.name}: {kind.help}" for kind in AGENT_KINDS.values())


def agent_kind(name: str) -> AgentKind:
    """The registered kind of that name; AgentKindError naming the kinds there are."""
    if name not in AGENT_KINDS:
        raise AgentKindError(f"unknown agent {name!r}; choose one of {', '.join(AGENT_KINDS)}")
    return AGENT_KINDS[name]


def agent_factory(kind: str, affordance: str | Path | None = None, policy: str | Path | None = None,
                  config: Hulc2Config = Hulc2Config()) -> AgentFactory:
    """Load what a kind needs once (AgentKindError or CheckpointError now, before any rollout) and return
    make(env, seed): a fresh agent for one rollout."""
    spec = agent_kind(kind)
    make_policy = language = None
    if "policy" in spec.checkpoints:
        make_policy, language = _policy_maker(kind, policy)
    predictor = _predictor(kind, affordance, language) if "affordance" in spec.checkpoints else None
    loaded = Loaded(predictor, make_policy, config)
    return lambda env, seed: spec.make(env, seed, loaded)


def make_agent(kind: str, env: PlayTableEnv, affordance: str | Path | None = None, policy: str | Path | None = None,
               seed: int = 0, config: Hulc2Config = Hulc2Config()) -> Agent:
    """One agent of a kind on env, with the checkpoints it needs."""
    return agent_factory(kind, affordance, policy, config)(env, seed)


def _checkpoint(kind: str, what: str, folder: str | Path | None) -> Path:
    if folder is None:
        raise AgentKindError(f"the {kind} agent needs a trained {what} checkpoint; choose one")
    if not Path(folder).is_dir():
        raise AgentKindError(f"the {what} checkpoint {folder} does not exist")
    return Path(folder)


def _predictor(kind: str, folder: str | Path | None, language=None) -> Predictor:
    from hulc2_app.affordance.predict import AffordancePredictor  # torch: only for the learned kinds
    from hulc2_app.affordance.runs import read_config

    folder = _checkpoint(kind, "affordance", folder)
    if language is not None and read_config(folder)["language_model"] != language.name:
        language = None  # trained with another sentence encoder: it loads its own
    return AffordancePredictor(folder, language)


def _policy_maker(kind: str, folder: str | Path | None) -> tuple[Callable[[int], Agent], object]:
    """(seed -> a PolicyAgent, the sentence encoder they share)."""
    from hulc2_app.policy.agent import PolicyAgent
    from hulc2_app.policy.checkpoint import read_config
    from hulc2_app.policy.encoders import FeatureEncoders

    folder = _checkpoint(kind, "policy", folder)
    encoders = FeatureEncoders.for_policy(read_config(folder), folder)
    first = PolicyAgent(folder, encoders)  # checks the checkpoint now; its sentence encoder serves every agent
    return (lambda seed: PolicyAgent(folder, encoders, first.language, seed=seed)), first.language
