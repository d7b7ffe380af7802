"""Errors a user can fix. The CLI prints ``str(err)`` as one line on stderr and exits non-zero."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the user's input (missing file, bad mesh, bad parameter).

    The message must be one line that says what is wrong and, where possible, how to fix it.
    """

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))
