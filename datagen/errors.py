"""User-facing errors: one line naming the problem and the fix, exit status 2."""
from renderers.errors import InvalidInput


class UserError(Exception):
    """Bad input to a command (flags, recipe, assets, output folder)."""


#: Every exception the command line reports as a one-line error with status 2.
USER_ERRORS = (UserError, InvalidInput)
