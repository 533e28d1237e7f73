"""The one root of the app's own errors: each says what is wrong and what to do, for a person.

The command line turns any of them into one line and exit status 2, the browser app into a
notification; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class Hulc2Error(Exception):
    """An error whose message is written for the user (a bad file, a bad setting, a refused action)."""
