"""The one base type of "the user asked for something wrong", which the ``sosmarl`` command catches.

Every package's bad-input error derives from :class:`InputError`: the world's
``BoxPushError``, the learner's ``ConfigError`` and ``CheckpointError``, the
run store's ``StoreSpecError``, the wire's ``WireError`` and the command
line's own ``UserError``. The command line catches this one type and prints
``error: <message>`` on one line with exit status 2, never a traceback.

It sits in the base level (``common``, beside ``common.atomic``) so that every
package can import it without an upward import, and it uses nothing but the
standard library.
"""


class InputError(ValueError):
    """Bad user input (a name, a value, a key, a file, a message); the message names it and what is accepted.

    A ``ValueError``, so that code catching ``ValueError`` keeps working.
    """
