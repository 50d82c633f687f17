"""Errors the CLI turns into one line on stderr and exit status 2."""


class UsageError(Exception):
    """Bad command-line input; the message is printed as one line, exit status 2."""
