"""Exception types raised by lavctl.

Every error meant for a user subclasses ``ValueError`` so that scripts can catch
bad input with the usual idiom; the CLI turns them into one-line messages.
"""

from __future__ import annotations

__all__ = ["LavctlError", "FileKeyError", "ModelFileError", "SimulationError", "DataFileError", "LavctlWarning"]


class LavctlError(ValueError):
    """Base class for errors caused by bad input to lavctl."""


class FileKeyError(LavctlError):
    """An input file (a model, a sweep spec) is wrong at a key: one line naming the file and the key.

    The message always starts with the file name and, where there is one, the
    dotted key (``servo.roll.ksp``) followed by what is wrong.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    key : str or None
        The dotted key (``servo.roll.ksp``), or None for the file as a whole.
    problem : str
        What is wrong.
    """

    def __init__(self, path, key: str | None, problem: str):
        self.path = str(path)
        self.key = key
        self.problem = problem
        where = f"{self.path}: {key}" if key else self.path
        # One line, whatever the file's keys or the parser's message contain.
        super().__init__(" ".join(f"{where}: {problem}".split()))


class ModelFileError(FileKeyError):
    """A vehicle description file is unreadable, incomplete or inconsistent.

    Parameters
    ----------
    path, key, problem
        As :class:`FileKeyError`.
    """


class SimulationError(LavctlError):
    """A simulation left the model's valid range (NaN, divergence, singular attitude).

    The message names the time and the state that went wrong.
    """


class DataFileError(LavctlError):
    """A measurement file (CSV) is unreadable or has a bad row or column.

    The message names the file, then the row (the line number, the header
    being line 1) and the column where there is one, then what is wrong.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    problem : str
        What is wrong.
    row : int, optional
        The line number (the header is line 1).
    column : str, optional
        The column's name.
    """

    def __init__(self, path, problem: str, *, row: int | None = None, column: str | None = None):
        self.path = str(path)
        self.row = row
        self.column = column
        self.problem = problem
        where = [self.path]
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column!r}")
        super().__init__(" ".join(f"{': '.join(where)}: {problem}".split()))


class LavctlWarning(UserWarning):
    """Something lavctl can go on with but a user should look at (a value far outside its usual range).

    The CLI prints each as one line ``lavctl: warning: <message>`` on stderr.
    """
