"""The one exception type for user mistakes.

Anything raised as :class:`EndoNavError` is a problem with the user's input
(a file, a command, a head) and is shown by the CLI as a single line
``error: <message>`` with exit code 2; anything else is a bug and keeps its
traceback.
"""


class EndoNavError(ValueError):
    """A clear, one-line problem with user input: say what is wrong and what was expected."""


class NotVisibleError(EndoNavError):
    """No feasible endoscope pose sees enough of the requested target (a property of the anatomy)."""


class InternalCheckError(RuntimeError):
    """An internal invariant failed (a bug, not a user mistake): the CLI keeps its traceback."""
