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

#: The control period of the flights and leg responses whose period is not an option
#: (tune's check flights, synth-leg-data's servo), s: the paper's 1 kHz.
CONTROL_DT = 1e-3
#: Control periods in one flight (simulate, tune's check flights) or one leg
#: response. A flight keeps ~770 B per period in its result and as much again in
#: the integration buffer (measured: 1.54 MB per 1000 periods), so 1e6 periods are
#: 1.5 GB and about a minute of flying: 1000 s at the paper's 1 kHz.
MAX_SAMPLES = 1_000_000
#: Camera frames in one synthetic experiment: 1e6 frames are 9 h of 30 fps video and a
#: 90 MB CSV file; the servo run behind them is bounded by :data:`MAX_SAMPLES` too.
MAX_FRAMES = 1_000_000
#: Control periods over all experiments of one identification. Every evaluation of the
#: model integrates them all with their sensitivities (measured: 39 us per period with
#: six free parameters, 24 doubles of state each), and a fit takes 30-100 evaluations:
#: 5e5 periods (500 s of data at 1 ms) are 20 s and 96 MB per evaluation.
MAX_IDENTIFY_PERIODS = 500_000
#: Integration substeps in one control period of the identification's servo model. Its
#: period is unrolled into generated C: 0.33 MB and ~2 s of compiling per substep
#: (measured: 2.6 MB and 16 s at 8 substeps, -O2), so 16 substeps (dt = 2 ms) compile
#: in about 30 s; --dt 0.0333 asked for 267 (a 120 MB file compiled for minutes).
MAX_IDENTIFY_SUBSTEPS = 16
#: Substeps in one period of a leg servo model built for simulation (CasADi's virtual
#: machine or a compiled chunk; the expression grows linearly with them): dt = 25 ms.
MAX_SERVO_SUBSTEPS = 200


def _label(name: str) -> str:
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
    check_count(count, limit, what, detail=f"{_label(duration_name)} {duration:g} s at {_label(dt_name)} {dt:g} s")
    return max(1, math.ceil(count - 1e-9))


def check_frames(duration: float, fps: float, *, duration_name: str = "duration", fps_name: str = "fps") -> None:
    """Refuse ``duration * fps`` camera frames above :data:`MAX_FRAMES`."""
    check_count(duration * fps, MAX_FRAMES, "camera frames",
                detail=f"{_label(duration_name)} {duration:g} s at {_label(fps_name)} {fps:g} Hz")


def check_identify_dt(dt: float, *, dt_name: str = "dt") -> int:
    """The identification's substeps per period at ``dt``, refused above :data:`MAX_IDENTIFY_SUBSTEPS`."""
    from .dynamics.servo import MAX_SUBSTEP_S, substeps_per_period

    if not (math.isfinite(dt) and dt > 0):
        raise LavctlError(f"{_label(dt_name)} {dt!r}: the servo model's period must be a positive number of seconds")
    n = substeps_per_period(dt)
    if n > MAX_IDENTIFY_SUBSTEPS:
        raise LavctlError(
            f"{_label(dt_name)} {dt:g} s: the identification's servo model takes at most {MAX_IDENTIFY_SUBSTEPS} "
            f"substeps of {MAX_SUBSTEP_S * 1e3:g} ms per period "
            f"(dt <= {MAX_IDENTIFY_SUBSTEPS * MAX_SUBSTEP_S * 1e3:g} ms; "
            f"its generated code grows with them); this is the servo's control period (1e-3 in the paper), "
            f"not the camera's frame period")
    return n
