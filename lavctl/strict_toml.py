"""The strict reader behind every TOML input of lavctl: the model file, the gains file, the sweep spec.

Each loader reads its file through :func:`read_toml`, so that a missing file, a folder, a
file that is not UTF-8, one that cannot be read and one that is not TOML are refused in
the same words, in one line naming the file; and names a key in its messages through
:func:`show_key` (as TOML writes it) with :func:`suggest` for a near miss. A UTF-8
byte-order mark is accepted everywhere. What a key may hold is each loader's own business
(:func:`lavctl.params.load_params`, :func:`lavctl.params.load_gains`,
:func:`lavctl.exploration.load_spec`).
"""

from __future__ import annotations

import difflib
import json
import tomllib
from collections.abc import Callable
from pathlib import Path

from .bounds import MAX_TOML_BYTES
from .fileio import input_problem

__all__ = ["read_toml", "read_toml_text", "show_key", "suggest"]


def read_toml(path, kind: str, error: Callable[[Path, str], Exception]) -> dict:
    """The TOML document in ``path``, or ``error(path, problem)`` raised with a one-line problem.

    Parameters and refusals as :func:`read_toml_text`, which also returns the text.
    """
    return read_toml_text(path, kind, error)[0]


def read_toml_text(path, kind: str, error: Callable[[Path, str], Exception]) -> tuple[dict, str]:
    """The TOML document in ``path`` and its text, or ``error(path, problem)`` raised with a one-line problem.

    Parameters
    ----------
    path : str or pathlib.Path
        The file. An empty string is refused, naming ``kind`` (``Path("")`` would be
        the current folder).
    kind : str
        What the file is, for the messages: ``"model file"``, ``"gains file"``, ``"sweep spec file"``.
    error : callable
        ``error(path, problem) -> Exception``: the loader's own error type, given the
        path and what is wrong (``"no such gains file"``, ``"not valid TOML: ..."``).

    Returns
    -------
    data : dict
        The parsed document.
    text : str
        The file's text (a byte-order mark removed).
    """
    if isinstance(path, str) and not path.strip():
        raise error(kind, "the path is empty")
    path = Path(path)
    too_much = input_problem(path, MAX_TOML_BYTES)
    if too_much:
        raise error(path, too_much)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise error(path, f"no such {kind}") from None
    except IsADirectoryError:
        raise error(path, f"is a folder, not a {kind}") from None
    except UnicodeDecodeError:
        raise error(path, "not a UTF-8 text file") from None
    except OSError as exc:
        raise error(path, f"cannot read the file ({exc.strerror or exc})") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        # tomllib's message ends with "(at line N, column M)": the line is named.
        raise error(path, f"not valid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays and tables recursively
        raise error(path, "not valid TOML here: arrays or tables nested deeper than the parser follows "
                          "(no lavctl file nests more than three levels)") from None


def show_key(key: str) -> str:
    """A key as TOML writes it: bare if it can be, else quoted (``parameters."body.mass"``).

    Parameters
    ----------
    key : str

    Returns
    -------
    str
    """
    bare = key and key.isascii() and key.replace("_", "").replace("-", "").isalnum()
    return key if bare else json.dumps(key, ensure_ascii=False)


def suggest(key: str, choices) -> str:
    """`` (did you mean 'x'?)`` for the nearest of ``choices`` to a wrong ``key``, or ``""``.

    Parameters
    ----------
    key : str
        The key or value as written.
    choices : iterable of str
        What it may be.

    Returns
    -------
    str
    """
    # A key differing only in case ("Tf") is too short for difflib's ratio to catch.
    close = [c for c in choices if c.lower() == key.lower()] or difflib.get_close_matches(key, list(choices), n=1,
                                                                                          cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""
