"""A harness for the bad-input suite: run the CLI on a refused input and check how it refused.

A refusal is right when the exit code is the expected one, stderr is one line naming
what is wrong (the file, key, row or option), nothing is a traceback, stdout is
empty, and no file outside the intended output changed. The last is checked by
hashing every file of the case's folder and of the project's ``models/`` before and
after the run.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
from dataclasses import dataclass, field
from pathlib import Path

from lavctl.cli import main

from .conftest import MODELS


def snapshot(*roots: Path) -> dict[str, str]:
    """SHA-256 of every regular file under ``roots`` (symlinks by their target text), by path."""
    digests = {}
    for root in roots:
        for path in sorted(Path(root).rglob("*")):
            if path.is_symlink():
                digests[str(path)] = "link:" + os.readlink(path)
            elif path.is_file():
                digests[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return digests


@dataclass(frozen=True)
class Refusal:
    """One bad input: the argv (``{tmp}`` stands for the case's folder) and what the message must name.

    ``setup`` (optional) takes the case's folder and writes the files the case needs;
    ``code`` is 1 for input and runtime errors, 2 for usage errors (argparse).
    """

    id: str
    argv: tuple[str, ...]
    names: tuple[str, ...]
    code: int = 1
    setup: object = None
    changes: tuple[str, ...] = field(default=())  # files the command may create, relative to {tmp}

    def run(self, tmp: Path) -> tuple[int, str, str]:
        """Run the CLI in ``tmp`` (already set up) and return (code, stdout, stderr)."""
        argv = [a.replace("{tmp}", str(tmp)) for a in self.argv]
        out, err = io.StringIO(), io.StringIO()
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = main(argv)
                except SystemExit as exc:  # argparse's usage errors
                    code = exc.code
        finally:
            os.chdir(cwd)
        return code, out.getvalue(), err.getvalue()


def assert_refused(case: Refusal, tmp: Path) -> str:
    """Run ``case`` in ``tmp`` and assert it was refused cleanly; returns the message."""
    if case.setup is not None:
        case.setup(tmp)
    before = snapshot(tmp, MODELS)
    code, out, err = case.run(tmp)
    assert code == case.code, f"exit {code}, wanted {case.code}; stderr: {err!r}"
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    if case.code == 2:  # argparse prints its usage line first, then the error
        lines = [ln for ln in lines if not ln.startswith(("usage:", " "))]
    assert len(lines) == 1, f"wanted one line, got {lines!r}"
    message = lines[0]
    for name in case.names:
        assert name.replace("{tmp}", str(tmp)) in message, f"{name!r} not named in {message!r}"
    assert out == "", f"stdout not empty: {out!r}"
    after = snapshot(tmp, MODELS)
    allowed = {str(tmp / c) for c in case.changes}
    changed = {p for p in before.keys() | after.keys() if before.get(p) != after.get(p)} - allowed
    assert not changed, f"files changed: {sorted(changed)}"
    return message
