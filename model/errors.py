"""Errors a user can cause (bad files, bad flags): the command line prints their message as one
line and exits with status 2, without a traceback."""


class UserError(Exception):
    """A problem with the user's input; the message is one line naming the file, field or flag."""


def shown(value, most: int = 60) -> str:
    """``value`` from an input as it may appear in an error line: its repr (which escapes line
    breaks and control characters), cut to ``most`` characters."""
    text = repr(value)
    return text if len(text) <= most else text[: most - 3] + "..."


def shown_name(name: str, most: int = 64) -> str:
    """A name from an input (a sample token, a camera) for an error line: as it is when it is
    printable and at most ``most`` characters, else :func:`shown`."""
    return name if len(name) <= most and name.isprintable() else shown(name, most)
