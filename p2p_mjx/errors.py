"""Errors a user can fix: the CLI prints them as one line `error: ...` and exits with code 2."""


class UserError(Exception):
    """Bad input from the user (a file, an argument, a policy): the message says what and where."""
