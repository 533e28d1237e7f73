"""What the command modules share: the usage error, the one way to print, the simulator and the annotation store."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any, TextIO

from hulc2_app.errors import Hulc2Error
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

