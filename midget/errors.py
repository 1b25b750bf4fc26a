"""The one exception type a user sees.

A `MidgetError` carries a single line that names the file (or option) and the
problem. The CLI prints it as ``midget: error: ...`` and exits with code 2;
library callers can catch it. Anything else escaping to the CLI is a bug.
"""


class MidgetError(Exception):
    """A user-facing error with a one-line message."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))
