"""The one exception type that the command line turns into a one-line message."""


class KorolError(Exception):
    """Bad input or state that the user can fix; the message says what to change."""
