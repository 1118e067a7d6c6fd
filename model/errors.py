"""Errors a user can cause (bad files, bad flags): the command line prints their message as one
line and exits with status 2, without a traceback."""


class UserError(Exception):
    """A problem with the user's input; the message is one line naming the file, field or flag."""
