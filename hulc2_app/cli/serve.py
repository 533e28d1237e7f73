"""`hulc2-app serve`, the default command: the browser app."""

from __future__ import annotations

import argparse
import sys

from hulc2_app.cli.common import AddCommand, UsageError
from hulc2_app.config import FOLDERS


def _serve(args: argparse.Namespace) -> dict | None:
    import errno
    import webbrowser

    from hulc2_app.ui.access import check_token

    if args.token is not None:
        try:
            check_token(args.token)
        except ValueError as exc:
            raise UsageError(f"--token: {exc}") from None
    if not _is_loopback(args.host) and not args.allow_remote:
        raise UsageError(f"--host {args.host} listens beyond this machine; add --allow-remote if that is intended")
    from hulc2_app.record.recorder import RecordingError
    from hulc2_app.ui.app import App, ListenError, ServeConfig
    from hulc2_app.ui.errors import UserError

    config = ServeConfig(host=args.host, port=args.port, recordings=args.recordings, models=args.models,
                         view_meshes=args.view_meshes, token=args.token, allow_remote=args.allow_remote)
    try:
        app = App(config)
    except ListenError as exc:
        hint = "pick another --port" if exc.errno == errno.EADDRINUSE else "check --host and --port"
        raise UsageError(f"{exc.strerror}; {hint}") from None
    except (OSError, RecordingError, UserError, ValueError) as exc:
        # Their messages are written for users (a file that cannot be read, a bad setting).
        raise UsageError(str(exc)) from None
    for result in app.controller.recovered:  # unfinished recordings found at start-up
        print(result.describe(), file=sys.stderr)
    print(f"hulc2-app is running at {app.url}  (Ctrl+C to stop)", flush=True)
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
    p.add_argument("--token", help="the access token the URL carries (default: a new one each launch; "
                                   "at least 16 of A-Z a-z 0-9 . _ ~ -)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a --host that is not a loopback address and any Host header (the token still applies)")
    p.add_argument("--headless", action="store_true", help="do not open a browser (servers, tests)")
    p.add_argument("--view-meshes", choices=("full", "low"), default="full",
                   help="the robot's meshes in the 3D view: full (~130k triangles) or low (~2.6k, the cameras' "
                        "low-poly set) for a browser without a GPU, which draws WebGL in software")
