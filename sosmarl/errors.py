"""The one exception type that means "the user asked for something wrong"."""


class UserError(ValueError):
    """A mistake in user input (a name, a value, a file); shown as one line, exit status 2.

    Library code raises it (or a subclass of ``ValueError`` it wraps) with a
    message that names the offending input and what would be accepted.
    """
