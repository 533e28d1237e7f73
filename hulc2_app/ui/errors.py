"""The one error the UI shows as a message rather than a traceback."""


class UserError(RuntimeError):
    """Something the user asked for cannot be done; the message says why and what to do."""
