"""The one error the UI shows as a message rather than a traceback."""

from hulc2_app.errors import Hulc2Error


class UserError(Hulc2Error, RuntimeError):
    """Something the user asked for cannot be done; the message says why and what to do."""
