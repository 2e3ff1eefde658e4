"""The one exception type that means "the user asked for something impossible"."""


class StarsmearError(ValueError):
    """A user error: bad option, unreadable or malformed file, impossible sensor.

    The CLI prints ``starsmear: error: <message>`` and exits with status 2.
    """


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, with what the user can do next (``str()``, e.g. "rerun with --resume").

    The CLI prints ``starsmear: interrupted; <message>`` and exits with status 130.
    """
