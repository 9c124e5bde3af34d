"""The one error type renderers raise for bad input.

It carries a single line that names the problem and the fix; the command
line prints it and exits with status 2.
"""


class InvalidInput(ValueError):
    """A scene, lens or budget that cannot be rendered as given."""
