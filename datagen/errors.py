"""User-facing errors: one line naming the problem and the fix, exit status 2."""
import errno

from renderers.errors import InvalidInput


class UserError(Exception):
    """Bad input to a command (flags, recipe, assets, output folder)."""


#: Every exception the command line reports as a one-line error with status 2.
USER_ERRORS = (UserError, InvalidInput)

#: errno values that mean the output's device (or the user's quota) is full.
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def is_disk_full(exc: BaseException) -> bool:
    """True for the OSError a write raises when the device or quota is full."""
    return isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS


def disk_full_message(exc: OSError) -> str:
    """The one line for a full disk: what failed, and that a rerun resumes."""
    where = f" writing {exc.filename}" if exc.filename else ""
    return (f"no space left on the device{where}; free space and rerun the same command "
            "(finished files are kept, unfinished ones were not written)")
