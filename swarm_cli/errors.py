"""The CLI's own user-error class (the libraries mark theirs with a `user_error` class attribute)."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in what the user asked for: printed as one line, exit code 2, no traceback."""

    user_error = True
