"""Errors shared by the CLI commands."""


class UserError(Exception):
    """An error caused by the user's input; printed as one line, exit code 2."""
