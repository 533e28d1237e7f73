"""`hulc2-app` sub-commands. `serve` (the default) starts the browser app; the rest run headless.

Each module here holds one group of commands, their arguments beside their handlers.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

# Offscreen rendering through EGL (Mesa on a CPU) unless the user chose another backend; set before
# any command module imports MuJoCo.
os.environ.setdefault("MUJOCO_GL", "egl")

from hulc2_app.cli import affordance, data, evaluate, human, language, plan, policy, serve, sim  # noqa: E402
from hulc2_app.cli.common import Handler, say  # noqa: E402
from hulc2_app.errors import Hulc2Error  # noqa: E402

_GROUPS = (serve, sim, data, affordance, policy, evaluate, language, plan)


def _parser() -> tuple[argparse.ArgumentParser, dict[str, Handler]]:
    parser = argparse.ArgumentParser(prog="hulc2-app", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command")
    handlers: dict[str, Handler] = {}
    kinds: dict[str, tuple[argparse._SubParsersAction, dict[str, Handler]]] = {}

    def add(name: str, help_text: str, handler: Handler, kind: str | None = None) -> argparse.ArgumentParser:
        if kind is None:
            p = sub.add_parser(name, help=help_text, description=help_text)
            handlers[name] = handler
        else:  # `train affordance`, `train policy`: one command, a sub-command per model kind
            if name not in kinds:
                group = sub.add_parser(name, help=f"{name} a model (see `{name} KIND --help`)")
                kinds[name] = (group.add_subparsers(dest="kind", required=True, metavar="KIND"), {})
                handlers[name] = lambda args, of=kinds[name][1]: of[args.kind](args)
            p = kinds[name][0].add_parser(kind, help=help_text, description=help_text)
            kinds[name][1][kind] = handler
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        return p

    for group in _GROUPS:
        group.add_commands(add)
    return parser, handlers


def _print_human(result: dict, command: str) -> None:
    """The result as lines and tables (human.py); `command` picks a command's own view ("cache prune")."""
    say(human.render(result, command))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["serve", *argv]  # serve is the default command: `hulc2-app --port 9000`
    parser, handlers = _parser()
    args = parser.parse_args(argv)
    command = " ".join(filter(None, (args.command, getattr(args, "kind", None))))  # "train policy"
    try:
        result = handlers[args.command](args)
    except Hulc2Error as exc:  # bad input, a bad file, a refused action: the message says what to do
        say(f"hulc2-app {command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl+C; a command may say what it leaves behind (collect's unfinished files)
        say(f"hulc2-app {command}: interrupted" + (f"; {exc}" if str(exc) else ""), file=sys.stderr)
        return 130
    except OSError as exc:  # a file the command needs cannot be read or written: say which, no traceback
        where = f" {exc.filename}" if exc.filename else ""
        say(f"hulc2-app {command}: cannot use{where} ({exc.strerror or exc}); check the path and its permissions",
            file=sys.stderr)
        return 1
    if result is None:
        return 0
    if args.json:
        # ensure_ascii (the default) writes every control character as \uXXXX: the JSON is inert in a terminal too
        print(json.dumps(result, indent=2, default=float))
    else:
        _print_human(result, " ".join(filter(None, (command, getattr(args, "action", None)))))
    return 0
