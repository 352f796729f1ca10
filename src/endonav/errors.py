"""Exception types, by whose problem it is.

Anything raised as :class:`EndoNavError` is a clear, one-line problem and is
shown by the CLI as a single line ``error: <message>`` without a traceback.
Its subclass :class:`PassInfeasible` is not the user's mistake but a pass
(or command) this head, scope and robot cannot serve; the examination
records it and goes on, and the CLI exits with 1 for it. Every other
:class:`EndoNavError` is a problem with the user's input (a file, a command,
a head): exit code 2. Anything else is a bug and keeps its traceback.
"""


class EndoNavError(ValueError):
    """A clear, one-line problem with user input: say what is wrong and what was expected."""


class NotVisibleError(EndoNavError):
    """No feasible endoscope pose sees enough of the requested target (a property of the anatomy)."""


class PassInfeasible(EndoNavError):
    """A pass that cannot be served with this head, scope and robot (not a user mistake).

    It is an :class:`EndoNavError` so that every place that shows a one-line
    problem (the web viewer, ``execute``'s per-pass failures) keeps doing so.

    Parameters
    ----------
    message : str
        One line, naming the pass.
    stage : str
        Where it was refused: ``"interpret"`` (the head lacks the structure),
        ``"preparation"``, ``"viewpoint"``, ``"planning"``, ``"safety"`` (the
        independent check of the plan), ``"ik"``, ``"execution check"`` (the timed joint spline
        checked before it runs), ``"execution"`` or ``"monitor"`` (the safety monitor stopped the run).
    reason : str, optional
        The message without the pass's name (default the message).
    """

    def __init__(self, message: str, stage: str, reason: str | None = None):
        super().__init__(message)
        self.stage = stage
        self.reason = message if reason is None else reason


class InternalCheckError(RuntimeError):
    """An internal invariant failed (a bug, not a user mistake): the CLI keeps its traceback."""
