"""A fake evaluator for the runner and table tests: cheap, deterministic, and able to be slow or to crash.

Its signature is the real one's (``evaluate_cases(context, cases) -> rows``); each metric is a pure numpy
function of the case's values, so any order of evaluation gives the same rows bit for bit.

Run as a module (``python -m tests.runner_fakes OUT LOG COUNT DELAY``), it sweeps COUNT cases into OUT on
two local workers the way the CLI would, exiting 130 on Ctrl-C: the signal test interrupts it.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lavctl.exploration.cases import METRICS, RESPONSE_POINTS, RESPONSES, Case, FlightSpec, no_responses

SPEC_TEXT = "# a fake sweep spec\nsamples = 1\n"
SPEC_HASH = "0123456789abcdef"
VERSION = "0.1.0"


@dataclass(frozen=True)
class FakeContext:
    """What the fake evaluator needs: where to log each evaluated key, how slow to be, which keys crash it.

    ``die_on`` keys make the worker process exit at once (as a segfault would); with ``die_once_dir`` set,
    only the first time (a marker file there remembers it).
    """

    log: str = ""
    delay_s: float = 0.0
    die_on: tuple[str, ...] = ()
    die_once_dir: str = ""
    raise_on: tuple[str, ...] = ()


def make_cases(count: int, seed: int = 0) -> list[Case]:
    """``count`` cases over two flights, two varied parameters (SI) and two gain sets."""
    rng = np.random.default_rng(seed)
    flights = (FlightSpec("pattern 1", (0.1, 0.0, 0.0), 10.0), FlightSpec("roll step", (0.0, 0.2, 0.0), 5.0))
    cases = []
    for i in range(count):
        values = (("body.mass", float(rng.uniform(2.0, 3.0))), ("servo.roll.kt", float(rng.uniform(0.01, 0.03))))
        cases.append(Case(flights[i % 2], values, "model" if i % 3 else "tuned", sample=i // 2))
    return cases


def fake_evaluate(context: FakeContext, cases: list[Case]) -> list[dict]:
    rows = []
    for case in cases:
        if case.key in context.die_on:
            marker = Path(context.die_once_dir or ".", f"died-{case.key}")
            if not context.die_once_dir or not marker.exists():
                if context.die_once_dir:
                    marker.write_text("")
                os._exit(3)
        if case.key in context.raise_on:
            raise RuntimeError(f"fake evaluator bug at {case.key}")
        if context.delay_s:
            time.sleep(context.delay_s)
        if context.log:
            with open(context.log, "a", encoding="ascii") as fh:  # one short O_APPEND write: not interleaved
                fh.write(case.key + "\n")
        rows.append(fake_row(case))
    return rows


def fake_row(case: Case) -> dict:
    v = np.array([x for _, x in case.values])
    ref = np.array(case.flight.reference_rad)
    row = {"key": case.key, "sample": case.sample, "flight": case.flight.name, "gain_set": case.gain_set}
    row.update(dict(case.values))
    if v[0] > 2.9:  # some cases leave the envelope: metrics undefined
        row.update({"status": "envelope", "message": "pitch left the envelope at t = 1.25 s"})
        row.update({m: math.nan for m in METRICS})
        row.update(no_responses())
        return row
    row.update({"status": "ok", "message": ""})
    t = np.linspace(0.0, case.flight.duration_s, RESPONSE_POINTS)
    for name, r in zip(RESPONSES, np.degrees(ref)):  # a first-order step of time constant v[1] + 0.1 s
        row[name] = (r * (1.0 - np.exp(-t / (abs(v[1]) + 0.1)))).tolist()
    for i, m in enumerate(METRICS):
        row[m] = float(np.sin((i + 1) * v[0] + 7.0 * v[1]) * np.exp(-np.sum(ref)) + i * case.flight.duration_s)
    row["yaw.rise_time_s"] = math.nan  # an axis not stepped
    return row


def main(argv: list[str]) -> int:
    """Run fake cases as ``lavctl sweep`` runs its cases: under the CLI's signal handling (a Ctrl-C that
    something swallows still ends the run; without it, one landing in the pool's own code under load
    was lost and the run ended 0)."""
    from lavctl import fileio
    from lavctl.cli._runtime import signals_raise
    from lavctl.exploration.runner import run_cases
    from lavctl.exploration.table import open_table

    out, log, count, delay = argv[0], argv[1], int(argv[2]), float(argv[3])
    try:
        with signals_raise():
            table = open_table(out, spec_hash=SPEC_HASH, spec_text=SPEC_TEXT, lavctl_version=VERSION, resume=True)
            run_cases(fake_evaluate, FakeContext(log=log, delay_s=delay), make_cases(count), table, workers=2,
                      group_size=2, progress=False)
            if fileio.commits_cancelled is not None:
                raise fileio.commits_cancelled
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
