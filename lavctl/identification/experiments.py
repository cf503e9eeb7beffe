"""Leg motion experiments: the measurement files of the paper's Section 2.

The paper films two LEDs on a leg at 30 fps while a micro computer logs the
reference angle, computes the leg angle in every frame from the LEDs' image
coordinates, and fits the servo model to it. One experiment is one CSV file
with a header row; the columns, in any order:

============================  ===============================================
``t_s``                       time, s; strictly increasing
``theta_ref_deg``             reference angle, deg; held from its row until
                              the next row
``omega_ref_deg_s``           optional: reference rate of Eq. (6), deg/s, held
                              likewise (0 when the column is absent, as for
                              plain steps)
``theta_deg``                 measured leg angle, deg, **or**
``led1_x_px`` ...             the LEDs' image coordinates, px: ``led1_x_px,
                              led1_y_px, led2_x_px, led2_y_px``, LED 1 nearer
                              the joint
``added_inertia_kg_m2``       optional, calibration: a known inertia added
                              about the joint axis for this experiment,
                              kg*m^2, >= 0 (0 when absent)
``added_gravity_moment_N_m``  optional, calibration: a known gravity moment
                              added, N*m, any sign; its torque is
                              ``-value * cos(theta)`` (0 when absent)
============================  ===============================================

Every row is a sample of the reference. A row whose measurement cells are all
empty is a reference sample only (for example the command log between two
frames, or a dropped frame); every other row is a camera frame. So the
reference can be given at the rate the servo received it while the angle is
known only at the frames, and the fit never interpolates the measurement.
Clocks are taken as one: the video's frame times and the log's times are on
the same time base. The leg is taken to be at rest at the first row.

Calibration experiments: angle data alone fix the servo's torques only as
ratios to the leg inertia J, so a calibration experiment runs with a known
load on the leg: a balanced added inertia (a dumbbell bar across the joint),
or, on the roll joint, a hanging mass, which adds its gravity moment
``m g r`` and its inertia ``m r^2``. Its file gives the load in the two
calibration columns, one value for the whole file: every row carries the
same number.

Angles from the LEDs (Section 2, step 4): the direction from LED 1 to LED 2
in the image, counter-clockwise from the image's +x axis with image y
pointing down, less the direction at which the leg angle is zero, times
:attr:`LedCamera.sense`; unwrapped along the frames.
"""

from __future__ import annotations

import csv
import difflib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataFileError
from ..bounds import MAX_CSV_BYTES
from ..fileio import atomic_path, input_problem

__all__ = [
    "TIME", "REFERENCE", "REFERENCE_RATE", "ANGLE", "LED_COLUMNS", "ADDED_INERTIA", "ADDED_GRAVITY_MOMENT", "COLUMNS",
    "LedCamera", "LegExperiment", "check_distinct_files", "check_distinct_experiments", "read_leg_experiment",
]

TIME = "t_s"
REFERENCE = "theta_ref_deg"
REFERENCE_RATE = "omega_ref_deg_s"
ANGLE = "theta_deg"
LED_COLUMNS = ("led1_x_px", "led1_y_px", "led2_x_px", "led2_y_px")
ADDED_INERTIA = "added_inertia_kg_m2"
ADDED_GRAVITY_MOMENT = "added_gravity_moment_N_m"
#: Per-file constants: (column, what a message calls the experiment, what it calls the value).
_CONSTANTS = (
    (ADDED_INERTIA, "an added-inertia", "added inertia"),
    (ADDED_GRAVITY_MOMENT, "a hanging-mass", "added gravity moment"),
)
COLUMNS = (TIME, REFERENCE, REFERENCE_RATE, ANGLE, *LED_COLUMNS, ADDED_INERTIA, ADDED_GRAVITY_MOMENT)

#: Two row times closer than this are taken as one instant on the control grid, s.
TIME_TOLERANCE = 1e-9
#: Longest experiment a file may span, s (the fit holds its 1 kHz states in memory).
MAX_SPAN_S = 600.0
#: LEDs closer than this in the image give no angle, px.
MIN_LED_SEPARATION_PX = 1.0
#: A frame whose angle leaves both neighbours by more than this, and comes back, is a bad frame, rad.
#: A leg moves at most a few hundred deg/s (a hobby servo's no-load speed is about 600 deg/s): 90 deg
#: out and back within two frame periods (67 ms at 30 fps) is 2700 deg/s, no leg's; an exchange of the
#: two LEDs in one row reads as 180 deg out and back.
SPIKE_RAD = math.radians(90.0)
#: ... and only when its neighbours are this close in time, s: 180 deg of travel in 0.2 s is 900 deg/s,
#: still no leg's, while a slow camera (2 fps) or dropped frames leave real steps between sparse frames.
SPIKE_WINDOW_S = 0.2
#: A jump between two frames this close in time that no leg makes (150 deg in 0.1 s is 1500 deg/s), s and rad.
JUMP_WINDOW_S = 0.1
JUMP_RAD = math.radians(150.0)
#: Jumps nearer 180 deg than this are called a swap of the LEDs in messages, rad.
SWAP_RAD = math.radians(30.0)
#: The LEDs are rigid on the leg, and the camera looks along the joint axis: their image separation
#: stays within a few per cent of its median (perspective, pixel noise). A frame at half or twice the
#: median has a wrong coordinate.
LED_SEPARATION_RATIO = 2.0
#: Largest |angle| a file may give, deg: no leg joint turns more than a full turn from its zero.
MAX_ANGLE_DEG = 360.0


@dataclass(frozen=True)
class LedCamera:
    """How LED image coordinates map to the leg angle, and back (for synthetic data).

    Attributes
    ----------
    zero_deg : float
        Image direction of LED 1 -> LED 2 when the leg angle is zero, deg,
        counter-clockwise from the image's +x axis (image y down).
    sense : {+1, -1}
        +1 if the leg angle grows counter-clockwise in the image, -1 if the
        camera looks at the joint from the other side.
    center_px : (float, float)
        Image position of the joint axis, px (projection only).
    scale_px_per_m : float
        Image scale at the LEDs' depth, px/m (projection only).
    led_radii_m : (float, float)
        Distances of LED 1 and LED 2 from the joint axis, m (projection only).
    """

    zero_deg: float = 0.0
    sense: int = 1
    center_px: tuple[float, float] = (640.0, 360.0)
    scale_px_per_m: float = 5000.0
    led_radii_m: tuple[float, float] = (0.015, 0.075)

    def __post_init__(self):
        if self.sense not in (1, -1):
            raise ValueError(f"LED camera sense must be +1 or -1, got {self.sense!r}")
        if not math.isfinite(self.zero_deg):
            raise ValueError(f"LED camera zero must be finite, got {self.zero_deg!r}")
        r1, r2 = self.led_radii_m
        if not (self.scale_px_per_m > 0 and 0 <= r1 < r2):
            raise ValueError("LED camera needs a positive scale and LED 1 nearer the joint than LED 2")

    def angle(self, led) -> np.ndarray:
        """Leg angle of each frame from the LED coordinates, rad.

        Parameters
        ----------
        led : array_like, shape (n, 4)
            ``x1, y1, x2, y2`` per frame, px.

        Returns
        -------
        ndarray, shape (n,)
            Unwrapped along the frames, the first within (-pi, pi].
        """
        led = np.asarray(led, dtype=float).reshape(-1, 4)
        direction = np.arctan2(-(led[:, 3] - led[:, 1]), led[:, 2] - led[:, 0])
        angle = np.unwrap(self.sense * (direction - math.radians(self.zero_deg)))
        if angle.size:
            angle -= 2 * math.pi * np.round(angle[0] / (2 * math.pi))
        return angle

    def project(self, theta) -> np.ndarray:
        """LED image coordinates of the leg at angles ``theta`` (rad), shape (n, 4), px."""
        theta = np.asarray(theta, dtype=float).ravel()
        direction = self.sense * theta + math.radians(self.zero_deg)
        cx, cy = self.center_px
        cols = []
        for r in self.led_radii_m:
            cols += [cx + self.scale_px_per_m * r * np.cos(direction), cy - self.scale_px_per_m * r * np.sin(direction)]
        return np.column_stack(cols)


@dataclass(frozen=True)
class LegExperiment:
    """One experiment: the reference given to a leg servo and the leg angle measured.

    Arrays have one entry per row of the file. Angles in rad inside.

    Attributes
    ----------
    name : str
        Where the data came from (the file's path).
    t : ndarray
        Row times, s, strictly increasing.
    theta_ref, omega_ref : ndarray
        Reference angle (rad) and rate (rad/s), each held until the next row.
    is_frame : ndarray of bool
        Rows that are camera frames.
    theta : ndarray
        Measured angle, rad; NaN on reference-only rows.
    led : ndarray, shape (n, 4) or None
        LED coordinates (px) when the angle was computed from them.
    has_rate : bool
        Whether the reference rate was given (``omega_ref_deg_s``).
    added_inertia : float
        Known inertia added about the joint axis for a calibration
        experiment, kg*m^2 (>= 0; 0 for a plain experiment).
    added_gravity_moment : float
        Known gravity moment added, N*m: the torque ``-added_gravity_moment *
        cos(theta)`` on the joint (0 for a plain experiment).
    """

    name: str
    t: np.ndarray
    theta_ref: np.ndarray
    omega_ref: np.ndarray
    is_frame: np.ndarray
    theta: np.ndarray
    led: np.ndarray | None = None
    has_rate: bool = False
    added_inertia: float = 0.0
    added_gravity_moment: float = 0.0

    def __post_init__(self):
        # Checked here too so that to_csv never writes a file read_leg_experiment refuses.
        if not (math.isfinite(self.added_inertia) and self.added_inertia >= 0):
            raise ValueError(f"added_inertia must be a finite number >= 0, kg*m^2, got {self.added_inertia!r}")
        if not math.isfinite(self.added_gravity_moment):
            raise ValueError(f"added_gravity_moment must be finite, N*m, got {self.added_gravity_moment!r}")

    @property
    def calibration(self) -> str:
        """What kind of experiment this is, for messages: "", "added inertia" or "hanging mass"."""
        if self.added_gravity_moment != 0:
            return "hanging mass"
        return "added inertia" if self.added_inertia != 0 else ""

    @property
    def t_frames(self) -> np.ndarray:
        """Frame times, s."""
        return self.t[self.is_frame]

    @property
    def theta_frames(self) -> np.ndarray:
        """Measured angle at the frames, rad."""
        return self.theta[self.is_frame]

    @property
    def n_frames(self) -> int:
        return int(np.count_nonzero(self.is_frame))

    def reference_on_grid(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The reference as the servo's controller sees it: sampled every ``dt`` from the first row.

        Sample k is the last row at or before ``t[0] + k dt`` and covers
        ``[t[0] + k dt, t[0] + (k + 1) dt)``. The grid reaches one sample past
        the last frame.

        Returns
        -------
        (theta_ref, omega_ref) : ndarrays
            rad and rad/s per control period.
        """
        t_end = self.t_frames[-1] - self.t[0]
        n = int(math.floor(t_end / dt + TIME_TOLERANCE / dt)) + 2
        grid = self.t[0] + np.arange(n) * dt
        row = np.searchsorted(self.t, grid + TIME_TOLERANCE, side="right") - 1
        return self.theta_ref[row], self.omega_ref[row]

    def columns(self) -> dict[str, np.ndarray]:
        """The file's columns by header name (user units; NaN where a cell is empty)."""
        cols = {TIME: self.t, REFERENCE: np.degrees(self.theta_ref)}
        if self.has_rate:
            cols[REFERENCE_RATE] = np.degrees(self.omega_ref)
        if self.led is not None:
            cols.update({name: self.led[:, k] for k, name in enumerate(LED_COLUMNS)})
        else:
            cols[ANGLE] = np.degrees(self.theta)
        # Written only when there is a load, so that a plain experiment's file stays as it was.
        for column, value in ((ADDED_INERTIA, self.added_inertia), (ADDED_GRAVITY_MOMENT, self.added_gravity_moment)):
            if value != 0:
                cols[column] = np.full(self.t.size, float(value))
        return cols

    def to_csv(self, path) -> Path:
        """Write the experiment in the file format above, atomically."""
        path = Path(path)
        cols = self.columns()
        with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(cols)
            for values in zip(*cols.values()):
                writer.writerow(["" if math.isnan(v) else repr(float(v)) for v in values])
        return path


def _number(cell: str, path, row: int, column: str) -> float:
    text = cell.strip()
    if not text:
        raise DataFileError(path, "empty cell", row=row, column=column)
    try:
        value = float(text)
    except ValueError:
        raise DataFileError(path, f"not a number: {text[:40]!r}", row=row, column=column) from None
    if math.isnan(value):
        measured = column in (ANGLE, *LED_COLUMNS)
        hint = " (leave the measurement cells empty for a row without a frame)" if measured else ""
        raise DataFileError(path, f"NaN{hint}", row=row, column=column)
    if not math.isfinite(value):
        raise DataFileError(path, f"not finite: {text[:40]!r}", row=row, column=column)
    return value


def _constant(cells: list[str], index: dict[str, int], path, line: int, seen: dict[str, tuple[float, int]]) -> None:
    """Check one row's calibration cells; ``seen`` keeps each column's first value and its row."""
    for column, experiment, quantity in _CONSTANTS:
        if column not in index:
            continue
        if not cells[index[column]].strip():
            raise DataFileError(
                path, f"empty cell: {experiment} experiment needs its {quantity} in every row", row=line, column=column
            )
        value = _number(cells[index[column]], path, line, column)
        if column == ADDED_INERTIA and value < 0:
            raise DataFileError(path, f"negative added inertia ({value:g} kg*m^2)", row=line, column=column)
        first = seen.setdefault(column, (value, line))
        if value != first[0]:
            raise DataFileError(
                path,
                f"{value!r} differs from {first[0]!r} in row {first[1]}: the {quantity} is one value per file",
                row=line,
                column=column,
            )


def _header(names: list[str], path) -> dict[str, int]:
    index: dict[str, int] = {}
    for k, raw in enumerate(names):
        name = raw.strip()
        if name not in COLUMNS:
            close = difflib.get_close_matches(name, COLUMNS, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (expected: {', '.join(COLUMNS)})"
            raise DataFileError(path, f"unknown column{hint}", row=1, column=name)
        if name in index:
            raise DataFileError(path, "appears twice in the header", row=1, column=name)
        index[name] = k
    for name in (TIME, REFERENCE):
        if name not in index:
            raise DataFileError(path, "missing from the header", row=1, column=name)
    leds = [c for c in LED_COLUMNS if c in index]
    if ANGLE in index and leds:
        raise DataFileError(path, f"give either {ANGLE} or the LED columns, not both", row=1, column=leds[0])
    if ANGLE not in index:
        if not leds:
            raise DataFileError(
                path, f"no measurement: the header needs {ANGLE} or the LED columns {', '.join(LED_COLUMNS)}", row=1
            )
        missing = [c for c in LED_COLUMNS if c not in index]
        if missing:
            raise DataFileError(path, "missing from the header (the LED coordinates come as four)", row=1,
                                column=missing[0])
    return index


def _wrap(angle):
    """Angles within (-pi, pi], rad."""
    return np.pi - np.mod(np.pi - angle, 2 * np.pi)


def _check_frames(path, t, theta, rows, *, leds: bool) -> None:
    """Refuse a frame no moving leg gives: a spike out and back (one bad or LED-swapped row) or a jump.

    ``t``, ``theta`` and ``rows`` are the frames' times (s), angles (rad) and line numbers. With LED
    data the angle's branch is arbitrary, so differences are wrapped; an angle column is taken as written.
    """
    if theta.size < 2:
        return
    d = np.diff(theta)
    if leds:
        d = _wrap(d)

    def what(jump):
        if leds and abs(abs(jump) - math.pi) < SWAP_RAD:
            return f"the angle jumps by {math.degrees(jump):+.0f} deg: LED 1 and LED 2 swapped"
        return f"the angle jumps by {math.degrees(jump):+.4g} deg"

    # Spikes: out of the neighbours' path and back in the next frame.
    for k in range(1, theta.size - 1):
        bridge = theta[k + 1] - theta[k - 1]
        bridge = _wrap(bridge) if leds else bridge
        if (abs(d[k - 1]) > SPIKE_RAD and abs(d[k]) > SPIKE_RAD and abs(bridge) < SPIKE_RAD
                and t[k + 1] - t[k - 1] <= SPIKE_WINDOW_S):
            raise DataFileError(path, f"{what(d[k - 1])} in this frame and back in the next (row {rows[k + 1]}): "
                                "a bad frame, no leg moves so", row=rows[k])
    # Jumps: fast enough to be no leg's, at the first or last frame or a stretch that stays off.
    for k in np.flatnonzero((np.abs(d) > JUMP_RAD) & (np.diff(t) <= JUMP_WINDOW_S)):
        raise DataFileError(path, f"{what(d[k])} in {1e3 * (t[k + 1] - t[k]):.0f} ms since the frame in row "
                            f"{rows[k]}: no leg moves so", row=rows[k + 1])


def check_distinct_files(paths) -> None:
    """Refuse two experiment files with the same bytes under different names, naming both.

    The same experiment fitted twice would pass for twice the data and halve its standard
    errors. Unreadable files are left to :func:`read_leg_experiment`, which names them.
    """
    import hashlib

    seen: dict[str, str] = {}
    for path in paths:
        too_much = input_problem(path, MAX_CSV_BYTES)  # before reading it whole
        if too_much:
            raise DataFileError(path, too_much)
        try:
            digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        except OSError:
            continue
        if digest in seen:
            raise DataFileError(path, f"byte-identical to {seen[digest]}: the same experiment given twice "
                                "(fitting it twice would halve its standard errors)")
        seen[digest] = str(path)


def check_distinct_experiments(experiments) -> None:
    """Refuse two :class:`LegExperiment` with the same samples under different names, naming both."""
    experiments = [e for e in experiments if isinstance(e, LegExperiment)]  # others are refused by the fit
    for i, a in enumerate(experiments):
        for b in experiments[:i]:
            same = (a.t.shape == b.t.shape and np.array_equal(a.t, b.t) and np.array_equal(a.theta_ref, b.theta_ref)
                    and np.array_equal(a.omega_ref, b.omega_ref) and np.array_equal(a.is_frame, b.is_frame)
                    and np.array_equal(a.theta, b.theta, equal_nan=True)
                    and (a.added_inertia, a.added_gravity_moment) == (b.added_inertia, b.added_gravity_moment))
            if same:
                raise DataFileError(a.name, f"the same samples as {b.name}: the same experiment given twice "
                                    "(fitting it twice would halve its standard errors)")


def _check_time_step(previous: float, time: float, path, line: int) -> None:
    if time <= previous:
        raise DataFileError(path, f"time not increasing ({time:g} s after {previous:g} s)", row=line, column=TIME)
    if time <= previous + TIME_TOLERANCE:
        raise DataFileError(path, f"{time - previous:.3g} s after the previous row ({previous:g} s): rows closer "
                                  f"than {TIME_TOLERANCE:g} s are one instant; times in the wrong unit?",
                            row=line, column=TIME)


def read_leg_experiment(path, camera: LedCamera | None = None) -> LegExperiment:
    """Read one experiment file (format in the module docstring).

    Parameters
    ----------
    path : str or pathlib.Path
    camera : LedCamera, optional
        Turns LED coordinates into angles; the default camera's zero is the
        image's +x axis, counter-clockwise positive.

    Returns
    -------
    LegExperiment

    Raises
    ------
    DataFileError
        Naming the file, row and column: unreadable file, unknown, missing or
        repeated column, empty or non-numeric cell, NaN, time not increasing,
        a frame with some coordinates missing, no frames at all; a frame no
        moving leg gives (the angle out by more than 90 deg and back: the two
        LEDs exchanged in one row, or a wrong cell; a jump of 150 deg within
        0.1 s), LEDs whose separation is off the file's median by a factor 2,
        an angle beyond a full turn; a calibration column with an empty cell, a negative added inertia or
        values differing between rows.
    """
    path = Path(path)
    camera = camera or LedCamera()
    too_much = input_problem(path, MAX_CSV_BYTES)
    if too_much:
        raise DataFileError(path, too_much)
    try:
        with path.open(encoding="utf-8-sig", newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise DataFileError(path, f"cannot read the file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise DataFileError(path, "not a UTF-8 text file") from None
    except csv.Error as exc:
        raise DataFileError(path, f"not a valid CSV file ({exc})") from None
    if not rows:
        raise DataFileError(path, "empty file: no header row")
    index = _header(rows[0], path)
    measured = [ANGLE] if ANGLE in index else list(LED_COLUMNS)
    t, ref, rate, meas, frame, lines = [], [], [], [], [], []
    constants: dict[str, tuple[float, int]] = {}
    for line, cells in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in cells):
            continue  # a blank line
        if len(cells) != len(rows[0]):
            raise DataFileError(path, f"has {len(cells)} cells, the header has {len(rows[0])}", row=line)
        time = _number(cells[index[TIME]], path, line, TIME)
        if t:
            _check_time_step(t[-1], time, path, line)
        t.append(time)
        ref.append(_number(cells[index[REFERENCE]], path, line, REFERENCE))
        rate.append(_number(cells[index[REFERENCE_RATE]], path, line, REFERENCE_RATE)
                    if REFERENCE_RATE in index else 0.0)
        given = [bool(cells[index[c]].strip()) for c in measured]
        if any(given) and not all(given):
            column = measured[given.index(False)]
            raise DataFileError(path, "empty cell in a frame "
                                "(leave all measurement cells empty for a row without a frame)",
                                row=line, column=column)
        frame.append(all(given))
        lines.append(line)
        meas.append([_number(cells[index[c]], path, line, c) for c in measured] if all(given)
                    else [math.nan] * len(measured))
        _constant(cells, index, path, line, constants)
    if not any(frame):
        raise DataFileError(path, "no measured frames (every row's measurement cells are empty)")
    span = t[-1] - t[0]
    if not (math.isfinite(span) and span <= MAX_SPAN_S):
        raise DataFileError(path, f"the rows span {span:g} s, more than {MAX_SPAN_S:g} s for one experiment "
                            "(is it in seconds?)", column=TIME)
    is_frame = np.array(frame)
    values = np.array(meas, dtype=float)
    led = None
    if measured == [ANGLE]:
        theta = np.radians(values[:, 0])
    else:
        led = values
        gap = np.hypot(values[:, 2] - values[:, 0], values[:, 3] - values[:, 1])
        close = is_frame & ~(gap >= MIN_LED_SEPARATION_PX)
        if close.any():
            k = int(np.argmax(close))
            raise DataFileError(path, f"the two LEDs are {gap[k]:.3g} px apart: no angle", row=lines[k],
                                column=LED_COLUMNS[2])
        frame_gap = gap[is_frame]
        median = float(np.median(frame_gap))
        odd = (frame_gap > LED_SEPARATION_RATIO * median) | (frame_gap < median / LED_SEPARATION_RATIO)
        if odd.any():
            k = int(np.argmax(odd))
            row = np.asarray(lines)[is_frame][k]
            raise DataFileError(path, f"the two LEDs are {frame_gap[k]:.4g} px apart against {median:.4g} px in the "
                                "file's other frames: a coordinate is wrong (the LEDs are fixed on the leg)", row=row)
        theta = np.full(len(t), math.nan)
        theta[is_frame] = camera.angle(values[is_frame])
    _check_frames(path, np.array(t)[is_frame], theta[is_frame], np.asarray(lines)[is_frame], leds=led is not None)
    for name, values_deg in ((ANGLE, None if led is not None else values[:, 0]), (REFERENCE, np.array(ref))):
        if values_deg is None:
            continue
        far = np.abs(values_deg) > MAX_ANGLE_DEG
        if far.any():
            k = int(np.argmax(far))
            raise DataFileError(path, f"{values_deg[k]:g} deg is more than a full turn: no leg angle",
                                row=lines[k], column=name)
    return LegExperiment(
        name=str(path),
        t=np.array(t),
        theta_ref=np.radians(ref),
        omega_ref=np.radians(rate),
        is_frame=is_frame,
        theta=theta,
        led=led,
        has_rate=REFERENCE_RATE in index,
        added_inertia=constants.get(ADDED_INERTIA, (0.0,))[0],
        added_gravity_moment=constants.get(ADDED_GRAVITY_MOMENT, (0.0,))[0],
    )
