"""Errors in the browser: the one the UI raises itself, and how any app error reaches the user."""

from __future__ import annotations

import viser

from hulc2_app.errors import Hulc2Error


class UserError(Hulc2Error, RuntimeError):
    """Something the user asked for cannot be done; the message says why and what to do."""


def notify_error(client: viser.ClientHandle | None, exc: Exception) -> None:
    """Show an error's message to the browser that asked (a red notification instead of a traceback)."""
    if client is not None:
        client.add_notification("Cannot do that", str(exc), color="red", auto_close_seconds=8.0)
