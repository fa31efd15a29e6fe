"""The command line's own bad-input error; every package's bad-input error derives from the same base."""

from common.input_error import InputError


class UserError(InputError):
    """A mistake in a command's input (a flag, a path, a value); shown as one line, exit status 2.

    The command modules raise it with a message that names the offending input and what would be
    accepted. Library code raises its own :class:`~common.input_error.InputError` subclass
    (``BoxPushError``, ``ConfigError``, ``CheckpointError``, ...), which ``sosmarl`` catches the same way.
    """
