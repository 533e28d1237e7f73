"""`hulc2-app serve`, the default command: the browser app."""

from __future__ import annotations

import argparse
import sys

from hulc2_app.cli.common import AddCommand, UsageError


def _serve(args: argparse.Namespace) -> dict | None:
    import ipaddress
    import socket
    import webbrowser

    try:
        loopback = ipaddress.ip_address(socket.gethostbyname(args.host)).is_loopback
    except (OSError, ValueError):
        raise UsageError(f"cannot resolve --host {args.host}") from None
    if not loopback and not args.allow_remote:
        raise UsageError(f"--host {args.host} listens beyond this machine; add --allow-remote if that is intended")
    from hulc2_app.ui.app import App, ServeConfig

    try:
        app = App(ServeConfig(args.host, args.port, args.recordings, args.models))
    except OSError as exc:
        raise UsageError(f"cannot listen on {args.host}:{args.port} ({exc}); pick another --port") from None
    for result in app.controller.recovered:
        kept = f"{result.frames} frames kept in {result.recovered}" if result.recovered else "nothing was complete"
        print(f"recovered unfinished recording {result.original}: {kept} (original in {result.kept_original})",
              file=sys.stderr)
    print(f"hulc2-app is running at {app.url}  (Ctrl+C to stop)", flush=True)
    if not args.headless:
        webbrowser.open(app.url)
    try:
        app.wait()
    finally:
        app.close()
    return None


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    p = add("serve", "start the browser app (default)", _serve)
    p.add_argument("--recordings", default="recordings", help="recordings folder (unfinished ones are recovered)")
    p.add_argument("--models", default="models", help="training runs folder (the Train and Affordance tabs)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--allow-remote", action="store_true", help="allow a --host that is not a loopback address")
    p.add_argument("--headless", action="store_true", help="do not open a browser (servers, tests)")
