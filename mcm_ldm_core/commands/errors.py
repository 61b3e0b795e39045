"""The error every ``mcm-ldm`` sub-command raises for the user: one line, exit code 2 (`cli.EXIT_USER_ERROR`)."""


class CommandError(Exception):
    """A one-line error for the user; the command exits with code 2."""
