"""What the command modules share: the usage error, the one way to print, the simulator and the annotation store,
and the flags of the commands that run an agent (`plan --execute`, `eval`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any, TextIO

from hulc2_app.agent.kinds import AGENT_KINDS
from hulc2_app.errors import Hulc2Error
from hulc2_app.planning.closed_loop import LoopConfig
from hulc2_app.planning.factory import BACKENDS
from hulc2_app.training.settings import ConfigError, add_arguments, on_command_line, values_from
from hulc2_app.untrusted import terminal_text

Handler = Callable[[argparse.Namespace], Any]
# add(command, help, handler) registers a command; add(command, help, handler, kind) one model kind's
# sub-command of it (`train affordance`); either returns the parser to add arguments to.
AddCommand = Callable[..., argparse.ArgumentParser]


class UsageError(Hulc2Error):
    """Bad command-line input; printed without a traceback."""


def say(text: object, file: TextIO | None = None) -> None:
    """Print a line for people. What the commands print quotes text they did not write (a planner's reply, a
    file's name or contents), so control characters are shown as escapes: a terminal would obey them (clear the
    screen, write the clipboard through OSC 52)."""
    print(terminal_text(text), file=sys.stdout if file is None else file, flush=True)


def open_env(render: bool):
    """The play table, rendering the cameras or not."""
    from hulc2_app.config import SimConfig
    from hulc2_app.sim.env import PlayTableEnv

    return PlayTableEnv(SimConfig(render=render))


def open_store(recordings: str):
    """The annotation database of a recordings folder; StoreError (one line, like every Hulc2Error) if
    it is unreadable."""
    from hulc2_app.annotate.store import AnnotationStore
    from hulc2_app.config import FOLDERS

    return AnnotationStore(FOLDERS.database_path(recordings))


# the flags `plan --execute` and `eval` share: the planner backend, the closed loop's bounds, the checkpoints
def llm_arguments(p: argparse.ArgumentParser) -> None:
    """The backend's flags (plan and eval --abstract); the key only from the environment, never a flag."""
    p.add_argument("--backend", choices=BACKENDS, default="offline",
                   help="offline: the built-in planner; openai: an OpenAI-compatible server (llama.cpp, Ollama, "
                        "vLLM, OpenAI) at HULC2_LLM_BASE_URL / OPENAI_BASE_URL, key in HULC2_LLM_API_KEY / "
                        "OPENAI_API_KEY")
    p.add_argument("--llm-url", help="the server's base URL, e.g. http://127.0.0.1:8080/v1 (default: the environment)")
    p.add_argument("--llm-model", help="the model name the server knows (default: HULC2_LLM_MODEL / OPENAI_MODEL)")
    p.add_argument("--llm-endpoint", choices=("chat", "completions"), help="chat (default) or plain completions")
    add_arguments(p, LoopConfig)  # --max-retries, --max-replans, --max-subtasks (planning/closed_loop.py)


def loop_config(args: argparse.Namespace):
    """The closed loop's bounds from the flags (a ConfigError names the flag)."""
    try:
        return LoopConfig(**values_from(args, LoopConfig))
    except ConfigError as exc:
        raise UsageError(on_command_line(exc, LoopConfig)) from None


def llm_config(args: argparse.Namespace):
    """The LLMConfig the flags and the environment give (None for the offline backend)."""
    if args.backend != "openai":
        return None
    from hulc2_app.planning.llm import LLMConfig

    return LLMConfig.from_env(base_url=args.llm_url, model=args.llm_model, endpoint=args.llm_endpoint)


def _checkpoint(kind: str, what: str, chosen: str | None, models: str) -> str | None:
    """The chosen checkpoint, else the active one of its kind in models (the Train tab's choice)."""
    if what not in AGENT_KINDS[kind].checkpoints:
        return None
    if chosen:
        return chosen
    from hulc2_app.model_kinds import MODEL_KINDS  # torch: only when a checkpoint is looked up

    run = MODEL_KINDS[what].runs.active(models)
    if run is None:
        raise UsageError(f"the {kind} agent needs a {what} model and {models} has no usable one; train one "
                         f"(`train {what}`) or name one with --{what}")
    return str(run.path)


def agent_checkpoints(kind: str, args: argparse.Namespace) -> tuple[str | None, str | None]:
    """(affordance, policy) for the agent kind from --affordance/--policy, else the active ones in --models."""
    return (_checkpoint(kind, "affordance", args.affordance, args.models),
            _checkpoint(kind, "policy", args.policy, args.models))
