"""Files read whole and files written, as classes: every input kind, every writer.

Inputs: a device (``/dev/zero`` never ends), a named pipe (a read would wait forever), a
file beyond the kind's size bound (sparse here, so nothing large is written) and, for the
TOML kinds, arrays nested thousands deep (tomllib recursed into a 3,000-line
RecursionError) are refused in one line naming the file before a byte is read. Outputs: a
device or a pipe is never replaced by a regular file, through the CLI or the Python API
(``FlightResult.to_csv`` once replaced ``/dev/null`` when run as root).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from lavctl.bounds import MAX_CSV_BYTES, MAX_TOML_BYTES

from .refusal import Refusal, assert_refused

#: Input kind -> (the command reading the file named {f}, the kind's size bound, TOML or not).
KINDS = {
    "model file": (("params", "--model", "{f}"), MAX_TOML_BYTES, True),
    "gains file": (("simulate", "--pattern", "1", "--gains", "{f}"), MAX_TOML_BYTES, True),
    "sweep spec": (("sweep", "{f}", "--out", "out"), MAX_TOML_BYTES, True),
    "leg data": (("identify", "{f}", "--axis", "roll"), MAX_CSV_BYTES, False),
}


def _device(folder):
    return "/dev/zero", None


def _pipe(folder):
    os.mkfifo(folder / "in.toml")
    return str(folder / "in.toml"), "a named pipe"


def _large(limit):
    def make(folder):
        with open(folder / "in.toml", "wb") as fh:
            fh.truncate(limit + 1)  # sparse: no disk used
        return str(folder / "in.toml"), f"an input file here is at most {limit / 1024**2:.0f} MB"
    return make


def _nested(folder):
    (folder / "in.toml").write_text("x = " + "[" * 3000 + "1" + "]" * 3000 + "\n", encoding="utf-8")
    return str(folder / "in.toml"), "nested deeper than the parser follows"


def _cases():
    for kind, (argv, limit, toml) in KINDS.items():
        makers = {"device": _device, "named pipe": _pipe, "too large": _large(limit)}
        if toml:
            makers["nested 3000 deep"] = _nested
        for bad, make in makers.items():
            yield pytest.param(argv, make, id=f"{kind}: {bad}")


@pytest.mark.parametrize("argv, make", list(_cases()))
def test_an_input_that_cannot_be_read_whole_is_refused_before_reading(tmp_path, argv, make):
    path, says = make(tmp_path)
    names = (path, says or "a character device")
    case = Refusal("input", tuple(a.replace("{f}", path) for a in argv), names)
    assert_refused(case, tmp_path)


def test_the_python_apis_writers_never_replace_a_device_or_a_pipe(tmp_path):
    import lavctl
    from lavctl import ClosedLoop, LavctlError

    flight = ClosedLoop(lavctl.load_vehicle(), allocation="rule", compile=False).fly(np.radians([5, 0, 0]), 0.02)
    os.mkfifo(tmp_path / "pipe.csv")
    for target, kind in (("/dev/null", "a character device"), (str(tmp_path / "pipe.csv"), "a named pipe")):
        with pytest.raises(LavctlError, match=f"is {kind}; lavctl writes regular files only"):
            flight.to_csv(target)
    assert os.path.exists("/dev/null") and not os.path.isfile("/dev/null")
    assert [p.name for p in tmp_path.iterdir()] == ["pipe.csv"]  # no temporary left beside it
