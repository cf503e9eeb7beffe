"""Exception types raised by lavctl.

Every error meant for a user subclasses ``ValueError`` so that scripts can catch
bad input with the usual idiom; the CLI turns them into one-line messages.
"""

from __future__ import annotations


class LavctlError(ValueError):
    """Base class for errors caused by bad input to lavctl."""


class ModelFileError(LavctlError):
    """A vehicle description file is unreadable, incomplete or inconsistent.

    The message always starts with the file name and, where there is one, the
    dotted key (``servo.roll.ksp``) followed by what is wrong.
    """

    def __init__(self, path, key: str | None, problem: str):
        self.path = str(path)
        self.key = key
        self.problem = problem
        where = f"{self.path}: {key}" if key else self.path
        # One line, whatever the file's keys or the parser's message contain.
        super().__init__(" ".join(f"{where}: {problem}".split()))


class SimulationError(LavctlError):
    """A simulation left the model's valid range (NaN, divergence, singular attitude).

    The message names the time and the state that went wrong.
    """
