"""User-facing errors: one line, no traceback, non-zero exit."""

from __future__ import annotations


class UserError(Exception):
    """A problem with the user's input (file, key, value) that the CLI reports in one line.

    The message must name the thing that is wrong (the file, column, key or value) and, where
    there is a closed set, the valid choices.
    """


class RetryableError(UserError):
    """A one-line error that a restart may cure (e.g. a camera that has not given a frame yet):
    exit status 1, which systemd's ``Restart=on-failure`` retries, instead of 2, which it does not."""

    exit_code = 1
