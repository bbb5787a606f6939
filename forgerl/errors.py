"""Errors that the command line turns into a one-line message and exit code 2."""


class InputError(ValueError):
    """Bad user input: the message names the bad value and what is allowed."""
