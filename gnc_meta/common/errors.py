"""User errors: the CLI prints their message on one line and exits with code 2."""


class UserError(Exception):
    """Bad input from the user (a name, a value, a missing file), not a bug."""
