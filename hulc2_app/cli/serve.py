"""`hulc2-app serve`, the default command: the browser app."""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING

from hulc2_app.cli.common import AddCommand, UsageError, say
from hulc2_app.config import FOLDERS

if TYPE_CHECKING:
    from hulc2_app.ui.app import ServeConfig

TOKEN_ENV = "HULC2_TOKEN"  # the token where `ps` does not show it (a flag's value is in every user's process list)
MAX_TOKEN_LINE = 4096  # characters of a --token-file's first line read; a token is tens of them


def _read_token_file(path: str) -> str:
    """The first line of a token file, stripped; UsageError (one line) if it cannot be read or is empty."""
    try:
        with open(path, encoding="utf-8") as f:
            line = f.readline(MAX_TOKEN_LINE)
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else "not UTF-8 text"
        raise UsageError(f"cannot read --token-file {path} ({reason}); give a file whose first line is the token") from None
    if not line.strip():
        raise UsageError(f"--token-file {path} is empty; write the token on its first line")
    return line.strip()


def _token(args: argparse.Namespace) -> str | None:
    """The access token from --token, --token-file or the environment, in that order (None: a new one for this
    launch); a bad one is a UsageError naming where it came from."""
    from hulc2_app.ui.access import check_token

    if args.token is not None:
        token, source = args.token, "--token"
    elif args.token_file is not None:
        token, source = _read_token_file(args.token_file), f"--token-file {args.token_file}"
    elif os.environ.get(TOKEN_ENV):
        token, source = os.environ[TOKEN_ENV], TOKEN_ENV
    else:
        return None
    try:
        return check_token(token)
    except ValueError as exc:
        raise UsageError(f"{source}: {exc}") from None


def serve_config(args: argparse.Namespace) -> ServeConfig:
    """The app's ServeConfig from the arguments, without starting anything: the token resolved and checked, a
    host beyond this machine refused unless --allow-remote."""
    if not _is_loopback(args.host) and not args.allow_remote:
        raise UsageError(f"--host {args.host} listens beyond this machine; add --allow-remote if that is intended")
    token = _token(args)
    from hulc2_app.ui.app import ServeConfig  # at run time: importing it loads viser

    return ServeConfig(host=args.host, port=args.port, recordings=args.recordings, models=args.models,
                       view_meshes=args.view_meshes, token=token, allow_remote=args.allow_remote)


def _serve(args: argparse.Namespace) -> dict | None:
    import errno
    import webbrowser

    config = serve_config(args)
    from hulc2_app.record.recorder import RecordingError
    from hulc2_app.ui.app import App, ListenError
    from hulc2_app.ui.errors import UserError

    try:
        app = App(config)
    except ListenError as exc:
        hint = "pick another --port" if exc.errno == errno.EADDRINUSE else "check --host and --port"
        raise UsageError(f"{exc.strerror}; {hint}") from None
    except (OSError, RecordingError, UserError, ValueError) as exc:
        # Their messages are written for users (a file that cannot be read, a bad setting).
        raise UsageError(str(exc)) from None
    for result in app.controller.recovered:  # unfinished recordings found at start-up
        say(result.describe(), file=sys.stderr)
    say(f"hulc2-app is running at {app.url}  (Ctrl+C to stop)")
    if not args.headless:
        webbrowser.open(app.url)
    try:
        app.wait()
    finally:
        app.close()
    return None


def _is_loopback(host: str) -> bool:
    """Whether every address `host` stands for is this machine's loopback (IPv4 or IPv6)."""
    import ipaddress
    import socket

    try:
        infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except OSError:
        raise UsageError(f"cannot resolve --host {host}") from None
    return all(ipaddress.ip_address(info[4][0]).is_loopback for info in infos)


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    p = add("serve", "start the browser app (default)", _serve)
    p.add_argument("--recordings", default=FOLDERS.recordings, help="recordings folder (unfinished ones are recovered)")
    p.add_argument("--models", default=FOLDERS.models, help="training runs folder (the Train and Affordance tabs)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (IPv4 or IPv6, e.g. ::1)")
    p.add_argument("--port", type=int, default=8080)
    token = p.add_mutually_exclusive_group()
    token.add_argument("--token", help=f"the access token the URL carries (default: ${TOKEN_ENV}, else a new one each "
                                       "launch; at least 16 of A-Z a-z 0-9 . _ ~ -). A flag's value is visible to other "
                                       f"users in ps: prefer {TOKEN_ENV} or --token-file")
    token.add_argument("--token-file", metavar="PATH", help="read the access token from the first line of this file")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a --host that is not a loopback address and any Host header (the token still applies)")
    p.add_argument("--headless", action="store_true", help="do not open a browser (servers, tests)")
    p.add_argument("--view-meshes", choices=("full", "low"), default="full",
                   help="the robot's meshes in the 3D view: full (~130k triangles) or low (~2.6k, the cameras' "
                        "low-poly set) for a browser without a GPU, which draws WebGL in software")
