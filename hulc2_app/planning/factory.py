"""Which planner reads an abstract instruction: the built-in offline one or an OpenAI-compatible server, by
backend name (the CLI's --planner, the Agent tab's dropdown)."""

from __future__ import annotations

from hulc2_app.errors import Hulc2Error
from hulc2_app.planning.llm import LLMConfig, LLMPlanner
from hulc2_app.planning.offline import OfflinePlanner
from hulc2_app.planning.plan import Planner

BACKENDS = ("offline", "openai")


def make_planner(backend: str = "offline", llm=None) -> Planner:
    """The planner of a backend: 'offline' (built in) or 'openai' (llm: an LLMConfig, else read from the
    environment)."""
    if backend == "offline":
        return OfflinePlanner()
    if backend == "openai":
        return LLMPlanner(llm if llm is not None else LLMConfig.from_env())
    raise Hulc2Error(f"unknown planner backend {backend!r}; choose one of {', '.join(BACKENDS)}")
