"""Limits on the size of a request, checked before any work starts.

A duration typed in ms instead of s, a frame rate in mHz, a time step of a
camera frame: each asks for arrays or generated code many orders of magnitude
beyond what the commands are built for, and used to end in minutes of swapping,
a MemoryError or a killed process. Each function here refuses such a request
in one line naming the option (or argument) and the bound; the CLI calls them
with its option names before loading anything, the library with its argument
names as a safety net.

The bounds come from measured costs on the development machine (see each
constant); they sit one to two orders of magnitude above any use in the paper
or the tests.
"""

from __future__ import annotations

import math

from .errors import LavctlError

__all__ = ["MAX_SAMPLES", "MIN_FLIGHT_PERIODS", "MAX_PLANT_SUBSTEPS", "MAX_VERIFY_SOLVES", "MAX_FRAMES",
    "MAX_IDENTIFY_PERIODS", "MAX_IDENTIFY_SUBSTEPS_TOTAL", "MAX_IDENTIFY_DT_S", "MAX_SERVO_SUBSTEPS", "check_count",
    "check_samples", "check_flight", "check_frames", "option_label"]

#: Control periods in one flight (simulate, tune's check flights) or one leg
#: response. A flight keeps ~770 B per period in its result and as much again in
#: the integration buffer (measured: 1.54 MB per 1000 periods), so 1e6 periods are
#: 1.5 GB and about a minute of flying: 1000 s at the paper's 1 kHz.
MAX_SAMPLES = 1_000_000
#: Fewest control periods in a flight the CLI measures (simulate, tune's check flights): the
#: step metrics measure the last third of the flight, which must hold a few samples.
MIN_FLIGHT_PERIODS = 10
#: Plant integration substeps per control period of a closed loop (``ClosedLoop(substeps=)``):
#: each adds a copy of the step (12.5k operations) to the generated code and about 5 s to
#: its compile, so 16 compile in about 80 s; the default 1 is converged (docs/numerical-methods.md).
MAX_PLANT_SUBSTEPS = 16
#: IPOPT re-solves of ``simulate --verify-allocation``: about 5 ms each (measured: 100 in
#: 0.51 s), so 20,000 are 100 s.
MAX_VERIFY_SOLVES = 20_000
#: Camera frames in one synthetic experiment: 1e6 frames are 9 h of 30 fps video and a
#: 90 MB CSV file; the servo run behind them is bounded by :data:`MAX_SAMPLES` too.
MAX_FRAMES = 1_000_000
#: Control periods over all experiments of one identification: every evaluation of the
#: model keeps each period's state and sensitivities (up to 33 doubles), so 1.2e6 periods
#: (two of the reader's longest 600 s files at 1 ms) are 320 MB per evaluation.
MAX_IDENTIFY_PERIODS = 1_200_000
#: Integration substeps over all experiments of one identification: the cost of one
#: evaluation (measured: about 5 us per substep with six free parameters, and a fit takes
#: 30-100 evaluations), so 1e7 substeps (1250 s of data at any --dt) are about 50 s each.
MAX_IDENTIFY_SUBSTEPS_TOTAL = 10_000_000
#: Longest control period of the identification's servo model, s: a 20 Hz servo loop
#: (hobby servos run theirs at 50-333 Hz). The model folds one substep in a loop, so its
#: code does not grow with dt; the bound is what a servo model means, and catches a
#: period in ms typed as s.
MAX_IDENTIFY_DT_S = 0.05
#: Substeps in one period of a leg servo model built for simulation (CasADi's virtual
#: machine or a compiled chunk; the expression grows linearly with them): dt = 25 ms.
MAX_SERVO_SUBSTEPS = 200


def option_label(name: str) -> str:
    """How a message names an option: ``--dt`` as it is, a Python argument as ``dt =``."""
    return name if name.startswith("-") else f"{name} ="


def check_count(count: float, limit: int, what: str, *, detail: str) -> None:
    """Refuse ``count`` items of kind ``what`` above ``limit``; ``detail`` names the options that made them."""
    if not (math.isfinite(count) and count <= limit):
        raise LavctlError(f"{detail} is {count:.3g} {what}; at most {limit:.3g} are allowed")


def check_samples(duration: float, dt: float, *, duration_name: str = "duration", dt_name: str = "dt",
                  limit: int = MAX_SAMPLES, what: str = "control periods") -> int:
    """The number of periods ``duration / dt``, refused above ``limit``.

    Parameters
    ----------
    duration, dt : float
        Length and period, s (positive).
    duration_name, dt_name : str
        How the caller calls them (``"--duration"`` in the CLI, ``"duration"`` in the API).
    limit : int
    what : str
        What a period is, for the message.

    Returns
    -------
    int
        ``ceil(duration / dt)``.

    Raises
    ------
    LavctlError
        One line naming both and the bound.
    """
    count = duration / dt
    check_count(count, limit, what,
                detail=f"{option_label(duration_name)} {duration:g} s at {option_label(dt_name)} {dt:g} s")
    return max(1, math.ceil(count - 1e-9))


def check_flight(duration: float, dt: float, *, duration_name: str = "duration", dt_name: str = "dt") -> int:
    """The periods of a flight of ``duration`` at ``dt`` (s), refused below :data:`MIN_FLIGHT_PERIODS` or above
    :data:`MAX_SAMPLES`, naming both."""
    if duration < MIN_FLIGHT_PERIODS * dt * (1 - 1e-9):
        raise LavctlError(f"{option_label(duration_name)} {duration:g} s is shorter than {MIN_FLIGHT_PERIODS} control "
                          f"periods ({option_label(dt_name)} {dt:g} s): too short a flight to measure a step")
    return check_samples(duration, dt, duration_name=duration_name, dt_name=dt_name)


def check_frames(duration: float, fps: float, *, duration_name: str = "duration", fps_name: str = "fps") -> None:
    """Refuse ``duration * fps`` camera frames above :data:`MAX_FRAMES`."""
    check_count(duration * fps, MAX_FRAMES, "camera frames",
                detail=f"{option_label(duration_name)} {duration:g} s at {option_label(fps_name)} {fps:g} Hz")
