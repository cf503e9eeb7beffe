"""The attitude loop broken at the actuators: loop-at-a-time and disk margins.

The per-axis analysis (:mod:`lavctl.linear.axis_loops`) breaks each loop at its
torque command with the other axes open. A control engineer also breaks the
loop where the signals leave the computer: at each physical actuator
reference, with every other loop closed. Ten actuators carry the paper's
controller: the eight servo angle references and the two rotor speed
references (its servo rate references are 0).

**The loop.** With ``P`` the linear plant (:func:`lavctl.linear.linearize`)
from those ten inputs to the six measurements (pitch, roll, yaw angles, then
their rates), sampled at ``dt`` with zero-order hold, the controller of Eq. 18
is, in the negative-feedback convention ``u = -K y`` (references at 0),

    ``K = M [diag(kp), diag(kd) F]``

with ``M`` (10 x 3) the rows of :attr:`lavctl.linear.LinearModel.torque_map`
for the ten actuators (Eq. 19, the rotor split and the linearized
allocation) and ``F(z) = (1 - a) z / (z - a)``, ``a = exp(-dt / tf)``, the
optional first-order filter on the measured rate (``tf = 0`` or none:
``F = 1``, the paper). The plant's velocity states are dropped first: nothing
the loop measures depends on them, and their integrators would sit on the
unit circle of every closed loop.

* **Loop at a time** (:class:`ChannelMargins`): ``L_i`` is the transfer from a
  signal injected at actuator ``i`` to the controller's command for that
  actuator (sign of the negative-feedback convention), with the other nine
  loops closed. Closing it closes the whole loop, so every ``L_i`` has the
  same closed-loop poles; stability is decided once, from them, and an
  unstable loop gets no margins at all. The margins of each ``L_i`` are
  :func:`lavctl.linear.margins.loop_margins` (with its root-scan and Nyquist
  cross-checks unless ``check=False``).
* **Multiloop disk margin** (:class:`DiskMargin`): python-control's
  ``disk_margins`` of ``L_in = K P`` (10 x 10, broken at all plant inputs at
  once), the structured singular value of the balanced sensitivity over a
  diagonal complex perturbation, one per actuator, all at the same time
  (needs slycot's ``ab13md``).
* **Command noise** (:mod:`lavctl.linear.command_noise`): white gyro-rate and
  angle measurement noise through the same closed loop to the actuator
  commands, by the discrete H2 norm.

**Left and right yaw servos differ, by physics.** On the prototype at hover
(roll gains 0.2, 0.13 so that the loop is stable) the left yaw servos (FL, RL)
have a gain margin of 2.06 dB (at 111 rad/s, phase margin -48.6 deg) and the
right ones (FR, RR) 12.71 dB (at Nyquist, phase margin 24.4 deg), although
their torque-map rows are equal. It is no sign error: the reflection
``y -> -y`` maps the linear model (A to 3e-21 relative, B, C exactly) and the
torque map exactly onto those of the vehicle with the rotors' spins swapped,
and with the spins swapped the left and right margins exchange to 1e-9
(tests/test_actuators.py). The spin is the only thing that tells the sides
apart, and not through the rotors' angular momentum: the two rotors turn at
the same 384.04 rad/s at the trim, so their momenta cancel and the spin enters
no roll or pitch rate equation to first order (no gyroscopic coupling), and
with the rotor inertia 100 times smaller the margins are still 0.83 against
12.72 dB. What the spin sets is the fore-aft side effect of a yaw torque: it
is made by speeding up the rotor turning against it and slowing the other, so
its thrust moves the centre of thrust fore or aft, and Eq. 19 moves the CoG
after it with all four yaw servos (the torque map's yaw column, -43.8 rad per
N*m at FL and FR). A yaw servo's swing reacts on the base about z with
opposite signs on the two sides, while that fore-aft answer of the yaw loop
moves all four legs the same way, fore or aft, so the path "swing, reaction
torque, yaw loop, rotor split and CoG shift, the same servo" enters the left
and right loops with opposite signs. Without the CoG shift (yaw column zeroed) the
margins are 5.93 against 46.79 dB, without the thrust's pitch and heave
terms 2.02 against 9.12 dB: both paths carry it; the rotors' relative-speed
kinematics hardly (without their spin-odd terms FR is 12.7097 dB instead of
12.7093).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import control
import numpy as np
from scipy import linalg

from ..conventions import AXES, GYRO_NOISE_DENSITY_DEG_S, JOINT_NAMES, ROTORS
from ..fileio import finite_or_none
from .margins import MARGINAL_RATE, LoopMargins, loop_margins
from .estimator_loop import with_estimator
from .multirate import lift_controller, lift_plant
from .model import check_single_rate, input_delay, input_lag, output_lowpass

__all__ = [
    "ACTUATORS", "ACTUATOR_INPUTS", "MEASUREMENTS", "GYRO_NOISE_DENSITY_DEG_S", "ChannelMargins", "DiskMargin",
    "ActuatorLoops", "frequency_grid", "measured_plant", "pd_controller", "system_matrices", "closed_loop_a",
    "channel_loop", "input_loop", "actuator_loops", "multiloop_disk_margin", "plot_actuator_margins",
]

#: Plant inputs the paper's controller drives: 8 servo angle references, 2 rotor speed references.
ACTUATOR_INPUTS = tuple(range(8)) + (16, 17)
#: Their names: each servo by its joint (``"FL_yaw"``), each rotor by its place (``"front"``), as the
#: actuator metrics of a flight name them (:mod:`lavctl.conventions`).
ACTUATORS = (*JOINT_NAMES, *ROTORS)
#: Measurement names (angles rad, then rates rad/s), the controller's inputs.
MEASUREMENTS = tuple(f"{a}_angle" for a in AXES) + tuple(f"{a}_rate" for a in AXES)


#: Poles this close to the unit circle count as on it (not asymptotically stable).
_UNIT_CIRCLE_TOL = 1e-9


def _db(factor: float) -> float:
    if math.isnan(factor):
        return math.nan
    return 20.0 * math.log10(factor) if factor > 0 else -math.inf


# --------------------------------------------------------------------------------------------
# Frequencies


def frequency_grid(dt: float, *, n_log: int = 3000, n_lin: int = 2000) -> np.ndarray:
    """Frequencies strictly inside (0, pi/dt), rad/s: a log grid and a linear one merged.

    The log grid resolves the low frequencies, the linear one the decade below
    the Nyquist frequency, where the log grid's steps are widest. Two phase or
    gain crossings closer than one step can hide from each other; the ends
    (DC and Nyquist, where a real loop is real) are treated exactly apart
    (by :func:`lavctl.linear.margins.loop_margins`).
    """
    nyquist = math.pi / dt
    w = np.concatenate([np.logspace(-4, math.log10(nyquist), n_log), np.linspace(0, nyquist, n_lin + 1)])
    w = np.unique(w)
    return w[(w > 0) & (w < nyquist * (1 - 1e-9))]


def _disk(alpha: float) -> tuple[float, float, float]:
    """Balanced (skew 0) disk margin ``alpha`` as (lower gain, upper gain, phase deg).

    The disk ``|S - 1/2| < 1/alpha`` meets the real axis at the gain factors
    ``(2 - alpha)/(2 + alpha)`` and its inverse, and allows a phase change of
    ``2 atan(alpha / 2)`` (beyond ``alpha = 2``: any gain increase).
    """
    if alpha >= 2:
        return 0.0, math.inf, math.degrees(2 * math.atan(alpha / 2))
    return (2 - alpha) / (2 + alpha), (2 + alpha) / (2 - alpha), math.degrees(2 * math.atan(alpha / 2))


# --------------------------------------------------------------------------------------------
# Results


def _from_margins(name: str, default: float, doc: str) -> property:
    """A :class:`ChannelMargins` figure read from its ``LoopMargins`` field ``name`` (None: ``default``)."""
    return property(lambda self: self._read(getattr(self.margins, name), default), doc=doc)


@dataclass(frozen=True)
class ChannelMargins:
    """Loop-at-a-time margins at one actuator (the other nine loops closed).

    ``margins`` is :func:`lavctl.linear.margins.loop_margins` of that loop
    (crossings, phase crossings at DC and Nyquist, root-scan and Nyquist
    cross-checks); the flat fields below are read from it, with the
    conventions of this module's plots and tables instead of None: an
    infinite upward margin means no phase crossing asks a gain above 1, a
    lower margin of 0 that none lies below 1, nan a frequency or phase margin
    that does not exist. A negative phase margin is a phase lead that reaches
    -1 (the loop tolerates lag there up to its delay margin). The disk figures
    are the SISO balanced disk margin of this loop, with the frequency where
    it is least.
    """

    actuator: str
    margins: LoopMargins = field(repr=False)
    disk_margin: float
    disk_gain_range: tuple  # (lower, upper) factor
    disk_phase_margin_deg: float
    disk_frequency_rad_s: float
    message: str

    def _read(self, v, default: float) -> float:
        # nan for every figure if loop_margins did not find the loop stable (see the message).
        return (default if v is None else float(v)) if self.margins.stable else math.nan

    gain_margin = _from_margins("gain_margin", math.inf, "Upward factor; inf: no phase crossing above gain 1.")
    gain_margin_rad_s = _from_margins("gain_margin_rad_s", math.nan, "Its phase crossing, rad/s.")
    lower_gain_margin = _from_margins("downward_gain_margin", 0.0, "Downward factor; 0: none below gain 1.")
    lower_gain_margin_rad_s = _from_margins("downward_gain_margin_rad_s", math.nan, "Its phase crossing, rad/s.")
    phase_margin_deg = _from_margins("phase_margin_deg", math.nan,
                                     "Of the crossover with the smallest ``|PM|``; nan: no gain crossover.")
    crossover_rad_s = _from_margins("crossover_rad_s", math.nan, "That crossover, rad/s.")
    delay_margin_s = _from_margins("delay_margin_s", math.inf, "Least over the crossovers, s; inf: no crossover.")
    delay_margin_samples = _from_margins("delay_margin_samples", math.inf, "The same in samples.")
    delay_margin_rad_s = _from_margins("delay_margin_rad_s", math.nan,
                                       "The crossover that sets it, rad/s (not always the phase margin's).")

    @property
    def crossovers_rad_s(self) -> tuple:
        """Every gain crossover."""
        return tuple(c.frequency_rad_s for c in self.margins.gain_crossovers)

    @property
    def phase_margins_deg(self) -> tuple:
        """The phase margin at each crossover."""
        return tuple(self._read(c.phase_margin_deg, math.nan) for c in self.margins.gain_crossovers)

    @property
    def phase_crossings_rad_s(self) -> tuple:
        """Every phase crossing (-180 deg), DC and Nyquist included."""
        return tuple(c.frequency_rad_s for c in self.margins.phase_crossings)

    @property
    def gain_margin_db(self) -> float:
        return _db(self.gain_margin)

    @property
    def lower_gain_margin_db(self) -> float:
        return _db(self.lower_gain_margin)

    def to_dict(self) -> dict:
        return {
            "actuator": self.actuator,
            "gain_margin": finite_or_none(self.gain_margin), "gain_margin_db": finite_or_none(self.gain_margin_db),
            "gain_margin_rad_s": finite_or_none(self.gain_margin_rad_s),
            "lower_gain_margin": finite_or_none(self.lower_gain_margin),
            "lower_gain_margin_db": finite_or_none(self.lower_gain_margin_db),
            "lower_gain_margin_rad_s": finite_or_none(self.lower_gain_margin_rad_s),
            "phase_margin_deg": finite_or_none(self.phase_margin_deg),
            "crossover_rad_s": finite_or_none(self.crossover_rad_s),
            "delay_margin_s": finite_or_none(self.delay_margin_s),
            "delay_margin_samples": finite_or_none(self.delay_margin_samples),
            "delay_margin_rad_s": finite_or_none(self.delay_margin_rad_s),
            "disk_margin": finite_or_none(self.disk_margin),
            "disk_gain_range": [finite_or_none(v) for v in self.disk_gain_range],
            "disk_phase_margin_deg": finite_or_none(self.disk_phase_margin_deg),
            "disk_frequency_rad_s": finite_or_none(self.disk_frequency_rad_s),
            "crossovers_rad_s": [finite_or_none(v) for v in self.crossovers_rad_s],
            "phase_margins_deg": [finite_or_none(v) for v in self.phase_margins_deg],
            "phase_crossings_rad_s": [finite_or_none(v) for v in self.phase_crossings_rad_s],
            "nyquist_agrees": self.margins.nyquist_agrees,
            "stabilizing_gain_range": (None if self.margins.gain_range is None
                                       else self.margins.gain_range.to_dict()),
            "message": self.message,
        }


@dataclass(frozen=True)
class DiskMargin:
    """Multiloop (balanced) disk margin at the plant input: all ten actuators perturbed at once.

    Each actuator's gain may change by any factor in ``gain_range`` and its
    phase by up to ``phase_margin_deg``, all at the same time, independently,
    and the loop stays stable. ``alpha`` is the smallest over the frequency
    grid (an upper bound of the structured singular value, so a lower bound of
    the true margin), at ``frequency_rad_s``; the true margin on the grid lies
    between it and ``alpha_upper_bound``.
    """

    alpha: float
    gain_range: tuple  # (lower, upper) factor
    phase_margin_deg: float
    frequency_rad_s: float
    alpha_upper_bound: float  # from mu's lower bound (spectral radius, diagonal) on the grid
    message: str

    @property
    def gain_margin_db(self) -> float:
        return _db(self.gain_range[1])

    def to_dict(self) -> dict:
        return {"alpha": finite_or_none(self.alpha), "alpha_upper_bound": finite_or_none(self.alpha_upper_bound),
                "gain_range": [finite_or_none(v) for v in self.gain_range],
                "gain_margin_db": finite_or_none(self.gain_margin_db),
                "phase_margin_deg": finite_or_none(self.phase_margin_deg),
                "frequency_rad_s": finite_or_none(self.frequency_rad_s), "message": self.message}


@dataclass(frozen=True)
class ActuatorLoops:
    """The sampled attitude loop at its ten actuators (see the module docstring).

    Attributes
    ----------
    kp, kd : tuple of float
        Gains per axis (pitch, roll, yaw), N*m/rad and N*m*s/rad.
    derivative_filter_s : tuple of float
        Rate filter time constant per axis, s (0: none).
    dt : float
        The loop's period, s: the control period, or the servos' frame where the loop is
        lifted to it (:mod:`lavctl.linear.multirate`).
    actuators : tuple of str
        :data:`ACTUATORS`.
    plant : control.StateSpace
        Discrete plant, the ten actuator inputs to :data:`MEASUREMENTS`.
    controller : control.StateSpace
        Discrete ``K``, measurements to the ten actuator commands, ``u = -K y``.
    stable : bool
        Closed-loop poles all strictly inside the unit circle.
    poles : ndarray
        Closed-loop poles (z-plane).
    spectral_radius : float
        Largest ``|z|`` of them.
    channels : tuple of ChannelMargins
        One per actuator; empty when the loop is unstable.
    disk : DiskMargin or None
        Multiloop disk margin (None when unstable or not computed).
    message : str
        What the figures mean, or why there are none.
    frame_periods : int
        Control periods per servo frame (1: none): the plant and controller are lifted to
        the frame, their measurements are those of each of its samples.
    """

    kp: tuple
    kd: tuple
    derivative_filter_s: tuple
    dt: float
    actuators: tuple
    plant: control.StateSpace = field(repr=False)
    controller: control.StateSpace = field(repr=False)
    stable: bool
    poles: np.ndarray = field(repr=False)
    spectral_radius: float
    channels: tuple
    disk: DiskMargin | None
    message: str
    frame_periods: int = 1

    def channel(self, actuator: str) -> ChannelMargins:
        """The margins at the actuator named ``actuator`` (one of :data:`ACTUATORS`)."""
        for c in self.channels:
            if c.actuator == actuator:
                return c
        raise ValueError(f"actuator must be one of {', '.join(ACTUATORS)}, got {actuator!r}"
                         + ("" if self.stable else " (the loop is unstable: no channel margins)"))

    def to_dict(self) -> dict:
        unstable = self.poles[np.abs(self.poles) >= 1 - _UNIT_CIRCLE_TOL]
        return {
            "gains": {a: {"kp": self.kp[k], "kd": self.kd[k], "derivative_filter_s": self.derivative_filter_s[k]}
                      for k, a in enumerate(AXES)},
            "dt_s": self.dt,
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "unstable_poles": [{"re": float(p.real), "im": float(p.imag), "abs": float(abs(p)),
                                "frequency_rad_s": float(abs(np.angle(p)) / self.dt)} for p in unstable],
            "channels": [c.to_dict() for c in self.channels],
            "disk_margin": self.disk.to_dict() if self.disk is not None else None,
            "message": self.message,
        }


# --------------------------------------------------------------------------------------------
# The loop

    def describe(self, noise=None, *, gyro_noise_density_deg_s: float | None = None) -> str:
        """The loops in plain text (what ``lavctl analyze`` prints): each actuator's margins, the multiloop
        disk margin and, with ``noise`` (:func:`command_noise` of these loops), the command noise.

        Parameters
        ----------
        noise : CommandNoise, optional
            Omitted (None) for an unstable loop: the noise is then said to be unbounded.
        gyro_noise_density_deg_s : float, optional
            The gyro's noise density the noise was computed for, deg/s/sqrt(Hz)
            (default: ``noise``'s, else :data:`GYRO_NOISE_DENSITY_DEG_S`).
        """
        loops = self
        density = (gyro_noise_density_deg_s if gyro_noise_density_deg_s is not None
                   else noise.gyro_noise_density_deg_s if noise is not None else GYRO_NOISE_DENSITY_DEG_S)
        lines = ["actuator loops (broken at one actuator, the other nine closed):"]
        if not loops.stable:
            lines.append(f"  unstable: no margins. {loops.message}")
        else:
            lines.append(f"  {'actuator':<18}{'GM up [dB]':>12}{'GM down [dB]':>14}{'PM [deg]':>10}{'at [rad/s]':>12}"
                         f"{'delay [s]':>11}{'disk':>7}")
            for c in loops.channels:
                up = "unbounded" if math.isinf(c.gain_margin) else f"{c.gain_margin_db:+.1f}"
                down = "none" if c.lower_gain_margin == 0 else f"{c.lower_gain_margin_db:+.1f}"
                if math.isnan(c.phase_margin_deg):
                    pm, wc, dm = "none", "", ""  # |L| never crosses 1 at this actuator
                else:
                    pm, wc = f"{c.phase_margin_deg:.1f}", f"{c.crossover_rad_s:.4g}"
                    dm = f"{c.delay_margin_s:.3g}" if math.isfinite(c.delay_margin_s) else ""
                lines.append(f"  {c.actuator:<18}{up:>12}{down:>14}{pm:>10}{wc:>12}{dm:>11}{c.disk_margin:>7.3g}")
            if any(math.isnan(c.phase_margin_deg) for c in loops.channels):
                lines.append("  PM none: |L| never crosses 1 at that actuator (no phase or delay margin)")
            d = loops.disk
            if d is not None:
                hi = "unbounded" if not math.isfinite(d.gain_range[1]) else f"{d.gain_range[1]:.3g}"
                lines.append(f"  multiloop disk margin at the plant input: {d.alpha:.3g} "
                             f"(at most {d.alpha_upper_bound:.3g}) "
                             f"at {d.frequency_rad_s:.4g} rad/s: every actuator's gain by {d.gain_range[0]:.3g} "
                             f"to {hi} and phase ±{d.phase_margin_deg:.1f} deg, all at once")
        if noise is None:
            lines.append(f"command noise for gyro noise {density:g} deg/s/sqrt(Hz): "
                         "unbounded (the closed loop is unstable)")
        else:
            servos = ACTUATORS[:8]
            lines.append(f"predicted RMS command noise for gyro noise {density:g} deg/s/sqrt(Hz) "
                         f"({math.degrees(noise.rate_sample_std_rad_s):.3g} deg/s per sample):")
            for k, ax in enumerate(AXES):
                row = noise.servo_rms_by_axis_rad[k]
                j = int(np.argmax(row))
                lines.append(f"  from the {ax} gyro: worst servo {servos[j]} {math.degrees(row[j]):.3g} deg RMS; "
                             f"{ax} torque command {noise.torque_rms_N_m[k]:.3g} N*m RMS")
            lines.append("  servos, all sources: " + ", ".join(f"{s} {math.degrees(v):.3g}" for s, v in
                                                              zip(servos, noise.servo_rms_rad)) + " deg RMS")
            lines.append("  rotors: " + ", ".join(f"{r} {v:.3g} rad/s"
                                                  for r, v in zip(ACTUATORS[8:], noise.rotor_rms_rad_s))
                         + " RMS")
        return "\n".join(lines)


def _gain_arrays(gains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kp, kd, tf) per axis from a :class:`lavctl.params.Gains` or a mapping by axis.

    A mapping gives each axis an :class:`lavctl.params.AxisGains` or the triple
    ``(kp, kd, tf)``: the rate filter's time constant ``tf`` travels with the
    gains it shapes, so no caller can analyse a ``kd`` without its filter.
    """
    try:
        if isinstance(gains, Mapping):
            unknown = set(gains) - set(AXES)
            if unknown:
                raise ValueError(f"gains: unknown axis {sorted(unknown)[0]!r}; axes are {', '.join(AXES)}")
            triples = [_axis_triple(gains[a]) for a in AXES]
        else:
            triples = [_axis_triple(getattr(gains, a)) for a in AXES]
        kp, kd, tf = (np.array(v, dtype=float) for v in zip(*triples))
    except (KeyError, AttributeError, TypeError) as exc:
        raise ValueError(f"gains must give kp, kd and tf for each of {', '.join(AXES)} (a Gains, or a mapping "
                         f"by axis of AxisGains or (kp, kd, tf)), got {gains!r}") from exc
    for name, v in (("kp", kp), ("kd", kd), ("tf", tf)):
        bad = ~np.isfinite(v) | (v < 0)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"gains: {AXES[k]} {name} must be finite and non-negative, got {v[k]!r}")
    return kp, kd, tf


def _axis_triple(axis_gains) -> tuple[float, float, float]:
    """``(kp, kd, tf)`` of one axis from an AxisGains-like object or a sequence of three."""
    if hasattr(axis_gains, "kp"):
        return axis_gains.kp, axis_gains.kd, axis_gains.tf
    triple = tuple(axis_gains)
    if len(triple) != 3:
        raise TypeError(f"an axis's gains are (kp, kd, tf), got {axis_gains!r}")
    return triple


def measured_plant(model, dt: float) -> control.StateSpace:
    """The ten actuator inputs to the six measurements, sampled at ``dt`` with zero-order hold, with the
    flight's gyro filter and computation delay. States nothing measured depends on (the velocities, where
    no drag feeds them back) are removed first, by the structure of the exact Jacobians."""
    s = model.sys
    a, c = np.asarray(s.A), np.asarray(s.C)
    estimated = model.estimator is not None
    if estimated:  # the accelerometer's x and y, which the estimator's pitch and roll errors read
        c = np.vstack([c, np.asarray(model.force_c)[:2]])
    keep = _seen_states(a, c)
    b = np.asarray(s.B)[np.ix_(keep, list(ACTUATOR_INPUTS))]
    names = list(MEASUREMENTS) + (["specific_force_x", "specific_force_y"] if estimated else [])
    sub = control.ss(a[np.ix_(keep, keep)], b, c[:, keep], np.zeros((c.shape[0], len(ACTUATOR_INPUTS))),
                     inputs=list(ACTUATORS), outputs=names, name="vehicle_at_actuators")
    sampled = control.c2d(sub, dt, "zoh")
    if model.esc_lag_s is not None:  # the rotors' inputs (the last two) through the speed controllers' lag
        sampled = input_lag(sampled, [8, 9], math.exp(-dt / model.esc_lag_s))
    sampled = output_lowpass(sampled, [3, 4, 5, 6, 7] if estimated else [3, 4, 5], model.gyro_lowpass_hz,
                             model.gyro_lowpass_order)
    if estimated:  # the angles read are the estimator's (lavctl.linear.estimator_loop)
        sampled = with_estimator(sampled, AXES, [0, 1, 2], [3, 4, 5], [6, 7, None], *model.estimator, model.gravity)
        # The true yaw is no longer read (only its estimate, from the gyro): drop it, and whatever else
        # nothing read depends on; the estimate's offset from it, which nothing corrects, goes with it.
        keep = _seen_states(np.asarray(sampled.A), np.asarray(sampled.C))
        sampled = control.ss(np.asarray(sampled.A)[np.ix_(keep, keep)], np.asarray(sampled.B)[keep],
                             np.asarray(sampled.C)[:, keep], sampled.D, sampled.dt, inputs=sampled.input_labels,
                             outputs=sampled.output_labels, name=sampled.name)
    n = model.frame_periods(dt)
    if n > 1:
        check_single_rate(np.asarray(model.torque_map), "the loop at the actuators")
    return lift_plant(input_delay(sampled, model.delay_samples), n)


def _seen_states(a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Indices of the states the outputs see, directly or through others (A's structure): the rest are removed."""
    seen = np.any(c != 0, axis=0)
    while True:  # states that feed, through A, a state the outputs see
        grown = seen | np.any(a[seen] != 0, axis=0)
        if np.array_equal(grown, seen):
            return np.flatnonzero(seen)
        seen = grown


def pd_controller(torque_map: np.ndarray, kp, kd, tf, dt: float) -> control.StateSpace:
    """Eq. 18 with the rate filter as a discrete system: measurements (6) to actuator commands, ``u = -K y``.

    ``torque_map`` is (n_commands, 3): command per torque; ``tf`` per axis in s (0: no filter).
    The filter ``F(z) = (1 - a) z / (z - a)`` is realised as ``x+ = a x + r``,
    ``F r = a (1 - a) x + (1 - a) r``: unit DC gain, and the measured rate of
    the current sample enters the command at once, as in the paper's loop.
    """
    kp, kd, tf = (np.asarray(v, dtype=float) for v in (kp, kd, tf))
    filtered = np.flatnonzero(tf > 0)
    a = np.exp(-dt / tf[filtered])
    fd = np.ones(3)
    fd[filtered] = 1 - a
    d_tau = np.hstack([np.diag(kp), np.diag(kd * fd)])  # torque (3) from measurements (6)
    m = np.asarray(torque_map, dtype=float)
    n = filtered.size
    af = np.diag(a)
    bf = np.zeros((n, 6))
    bf[np.arange(n), 3 + filtered] = 1.0
    cf = np.zeros((3, n))
    cf[filtered, np.arange(n)] = kd[filtered] * a * (1 - a)
    return control.ss(af, bf, m @ cf, m @ d_tau, dt, inputs=list(MEASUREMENTS), name="pd")


def system_matrices(sys):
    """(A, B, C, D) of a system as float arrays."""
    return tuple(np.asarray(x, dtype=float) for x in (sys.A, sys.B, sys.C, sys.D))


def closed_loop_a(plant, controller, closed: np.ndarray) -> np.ndarray:
    """Closed-loop A with the loops at the actuators where ``closed`` (10,) is 1, open where 0."""
    ap, bp, cp, _ = system_matrices(plant)
    ak, bk, ck, dk = system_matrices(controller)
    bm = bp * closed  # the plant sees the controller's command only where the loop is closed
    return np.block([[ap - bm @ dk @ cp, -bm @ ck], [bk @ cp, ak]])


def channel_loop(loops: ActuatorLoops, actuator) -> control.StateSpace:
    """``L_i``: injection at actuator ``i`` to the command for it, the other loops closed.

    ``actuator`` is an index (0-9) or a name from :data:`ACTUATORS`. Negative
    feedback convention: closing it (``1 / (1 + L_i)``) closes the whole loop.
    """
    i = _actuator_index(actuator)
    closed = np.ones(len(ACTUATORS))
    closed[i] = 0.0
    a = closed_loop_a(loops.plant, loops.controller, closed)
    ap, bp, cp, _ = system_matrices(loops.plant)
    ak, _, ck, dk = system_matrices(loops.controller)
    b = np.concatenate([bp[:, [i]], np.zeros((ak.shape[0], 1))])
    c = np.hstack([dk[[i]] @ cp, ck[[i]]])
    return control.ss(a, b, c, np.zeros((1, 1)), loops.dt, inputs=[f"{ACTUATORS[i]}_in"],
                      outputs=[f"{ACTUATORS[i]}_return"], name=f"L_{ACTUATORS[i]}")


def input_loop(loops: ActuatorLoops) -> control.StateSpace:
    """``L_in = K P`` (10 x 10), the loop broken at all actuator inputs at once."""
    return control.series(loops.plant, loops.controller)


def _actuator_index(actuator) -> int:
    if isinstance(actuator, str):
        if actuator not in ACTUATORS:
            raise ValueError(f"actuator must be one of {', '.join(ACTUATORS)}, got {actuator!r}")
        return ACTUATORS.index(actuator)
    if not (isinstance(actuator, (int, np.integer)) and 0 <= actuator < len(ACTUATORS)):
        raise ValueError(f"actuator index must be an integer in 0..{len(ACTUATORS) - 1}, got {actuator!r}")
    return int(actuator)


def _channel_margins(name: str, ell: control.StateSpace, omega: np.ndarray, *, check: bool) -> ChannelMargins:
    """:func:`~lavctl.linear.margins.loop_margins` of ``L_i`` on ``omega``, and its disk margin with its frequency."""
    m = loop_margins(ell, frequencies=omega, disk=False, check=check)
    # The disk margin here rather than loop_margins': the same 1 / max |S - 1/2| on the same
    # grid, but the frequency where it is reached is wanted too.
    s = 1.0 / (1.0 + ell.frequency_response(omega).complex.ravel())
    dist = np.abs(s - 0.5)  # balanced sensitivity (S - T) / 2 = S - 1/2
    k = int(np.argmax(dist))
    alpha = 1.0 / dist[k]
    lo, hi, dpm = _disk(alpha)
    notes = list(m.messages)
    if not m.stable:  # the whole loop passed actuator_loops' test, only just: say so, never a margin
        notes.insert(0, f"loop_margins counts a closed-loop pole as on the unit circle (decay under "
                        f"{MARGINAL_RATE:g} /s): no margins")
    if m.stable and m.downward_gain_margin is None:
        notes.append("no phase crossing below gain 1: the gain can drop to 0 (loop opened) and stay stable")
    if m.phase_margin_deg is not None and m.phase_margin_deg < 0:
        notes.append(f"negative phase margin: a phase lead of {-m.phase_margin_deg:.1f} deg at "
                     f"{m.crossover_rad_s:.4g} rad/s reaches -1 (the loop tolerates lag there)")
    return ChannelMargins(name, m, alpha, (lo, hi), dpm, float(omega[k]), "; ".join(notes))


def _unstable_message(poles, plant, controller, dt) -> str:
    """Which poles are outside and which measurement their mode shows in most."""
    bad = poles[np.abs(poles) >= 1 - _UNIT_CIRCLE_TOL]
    a = closed_loop_a(plant, controller, np.ones(len(ACTUATORS)))
    vals, vecs = np.linalg.eig(a)
    cp = np.asarray(plant.C)
    parts = []
    for p in sorted(bad, key=lambda p: -abs(p))[:4]:
        v = vecs[:, int(np.argmin(np.abs(vals - p)))]
        y = np.abs(cp @ v[:cp.shape[1]])
        where = ("real, beyond z = -1 (the Nyquist frequency)" if p.real < 0 and abs(p.imag) < 1e-12
                 else f"at {abs(np.angle(p)) / dt:.4g} rad/s")
        axis = MEASUREMENTS[int(np.argmax(y[:3]))].removesuffix("_angle")
        parts.append(f"|z| = {abs(p):.5f}, {where}, mostly in {axis}")
    return (f"closed loop unstable: {bad.size} pole(s) on or outside the unit circle: " + "; ".join(parts)
            + ". No margins: they describe a stable loop only.")


def actuator_loops(model, gains, *, dt: float = 1e-3, omega=None, disk: bool = True,
                   check: bool = True) -> ActuatorLoops:
    """Loop-at-a-time margins at each actuator and the multiloop disk margin at the plant input.

    Parameters
    ----------
    model : lavctl.linear.LinearModel
        From :func:`lavctl.linear.linearize`.
    gains : lavctl.params.Gains or mapping
        The attitude gains of every axis with their rate filters: a ``Gains``
        (``.pitch.kp``, ``.pitch.kd``, ``.pitch.tf`` ...) or ``{axis:
        AxisGains or (kp, kd, tf)}``, in N*m/rad, N*m*s/rad and s (``tf`` the
        time constant of the first-order filter on the measured rate, 0 for
        none). The filter is part of the gains, never a separate argument, so
        the loop analysed is the loop flown.
    dt : float
        Sampling period, s (zero-order hold).
    omega : array, optional
        Frequency grid for the crossings (rad/s, inside (0, pi/dt)); default
        :func:`frequency_grid`.
    disk : bool
        Compute the multiloop disk margin (slycot; a few seconds).
    check : bool
        Cross-check each channel's margins by a root scan of its gain and the
        Nyquist count (``loop_margins(check=True)``); a disagreement shows in
        the channel's message.
    """
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive period in s, got {dt!r}")
    kp, kd, tf = _gain_arrays(gains)
    n = model.frame_periods(dt)
    plant = measured_plant(model, dt)
    controller = lift_controller(pd_controller(np.asarray(model.torque_map)[list(ACTUATOR_INPUTS)], kp, kd, tf,
                                               dt), n)
    dt = n * dt  # the loop's period: the servos' frame, where it is lifted
    poles = np.linalg.eigvals(closed_loop_a(plant, controller, np.ones(len(ACTUATORS))))
    radius = float(np.max(np.abs(poles)))
    stable = radius < 1 - _UNIT_CIRCLE_TOL
    common = dict(kp=tuple(map(float, kp)), kd=tuple(map(float, kd)), derivative_filter_s=tuple(map(float, tf)),
                  dt=float(dt), actuators=ACTUATORS, plant=plant, controller=controller, poles=poles,
                  spectral_radius=radius, stable=stable, frame_periods=n)
    if not stable:
        return ActuatorLoops(**common, channels=(), disk=None,
                             message=_unstable_message(poles, plant, controller, dt))
    w = frequency_grid(dt) if omega is None else np.asarray(omega, dtype=float)
    shell = ActuatorLoops(**common, channels=(), disk=None, message="")
    channels = tuple(_channel_margins(name, channel_loop(shell, i), w, check=check)
                     for i, name in enumerate(ACTUATORS))
    dm = multiloop_disk_margin(input_loop(shell), dt) if disk else None
    message = (f"closed loop stable (spectral radius {radius:.6f}); margins per actuator with the other nine "
               "loops closed" + ("" if disk else "; multiloop disk margin not computed"))
    return ActuatorLoops(**common, channels=channels, disk=dm, message=message)


def _perron_bound(m: np.ndarray) -> float:
    """``sigma_max(D m D^-1)`` with ``D = diag(sqrt(y / x))`` from the Perron vectors of ``|m|`` (an upper bound on mu).

    Any diagonal scaling bounds the structured singular value of scalar complex
    blocks from above; this one (Safonov's) is near the optimal one: on the
    vehicle's loops it equals slycot's ``ab13md`` to 1e-15, where the Osborne
    balance is 2-2.6 times above it.
    """
    a = np.abs(m)

    def perron(b):
        values, vectors = np.linalg.eig(b)
        return np.maximum(np.abs(vectors[:, int(np.argmax(values.real))].real), 1e-150)

    d = np.sqrt(perron(a.T) / perron(a))
    return float(np.linalg.norm(d[:, None] * m / d[None, :], 2))


def multiloop_disk_margin(ell: control.StateSpace, dt: float, *, omega=None) -> DiskMargin:
    """python-control's balanced ``disk_margins`` of a square loop, minimised over frequency.

    ``disk_margins`` bounds the structured singular value ``mu`` of ``S - I/2``
    from above (slycot's ``ab13md``), which costs up to minutes per frequency
    where ``S - I/2`` is nearly scalar (low frequencies, ``S`` near 0). So it
    is called only where it can matter: ``mu`` lies between the spectral
    radius (and the largest diagonal entry) and the largest singular value of
    the matrix scaled diagonally (the Osborne balance, or the Perron scaling of
    :func:`_perron_bound` where lower), so a frequency whose upper bound is below the
    grid's largest lower bound cannot hold the worst ``mu``, exactly; the
    survivors are evaluated largest upper bound first, and the search stops at
    the first whose upper bound is below the largest ``mu`` found (exact too).
    The survivors of ``omega`` (default :func:`frequency_grid` with 600 points),
    then a finer grid between the neighbours of the worst, go to
    ``disk_margins``. The loop's closed loop must be stable (the caller checks).
    """
    w = frequency_grid(dt, n_log=400, n_lin=200) if omega is None else np.asarray(omega, dtype=float)
    n = ell.ninputs

    def bounds(freqs):
        resp = ell.frequency_response(freqs).complex  # (n, n, len(freqs))
        m = np.linalg.inv(np.eye(n) + np.moveaxis(resp, 2, 0)) - 0.5 * np.eye(n)
        lower = np.maximum(np.max(np.abs(np.linalg.eigvals(m)), axis=1),
                           np.max(np.abs(np.diagonal(m, axis1=1, axis2=2)), axis=1))
        upper = np.array([min(np.linalg.norm(linalg.matrix_balance(mk, permute=False)[0], 2), _perron_bound(mk))
                          for mk in m])
        return lower, np.maximum(upper, lower)

    def worst(freqs, floor):
        lower, upper = bounds(freqs)
        mu_low = float(np.max(lower))
        keep = np.flatnonzero(upper >= max(floor, mu_low))
        if keep.size == 0:  # nothing here can beat the floor
            return math.inf, 0, mu_low
        # Largest upper bound first; once a frequency's upper bound is below the largest mu
        # found so far it cannot hold the worst, nor can any after it (branch and bound).
        best, k = math.inf, 0
        for i in keep[np.argsort(-upper[keep], kind="stable")]:
            if upper[i] * best * (1 + 1e-9) < 1.0:  # 1e-9: the bounds' rounding never prunes a tie
                break
            alpha = float(control.disk_margins(ell, freqs[i:i + 1], returnall=True)[0][0])
            if (alpha, i) < (best, k):
                best, k = alpha, int(i)
        return best, k, mu_low

    alpha, k, mu_low = worst(w, 0.0)
    fine = np.linspace(w[max(k - 1, 0)], w[min(k + 1, w.size - 1)], 41)
    alpha_f, j, mu_low_f = worst(fine, 1.0 / alpha)
    best, wbest = (alpha_f, float(fine[j])) if alpha_f < alpha else (alpha, float(w[k]))
    lo, hi, dpm = _disk(best)
    return DiskMargin(best, (lo, hi), dpm, wbest, 1.0 / max(mu_low, mu_low_f),
                      f"every one of the {n} loop gains may change within [{lo:.3g}, "
                      + (f"{hi:.3g}]" if math.isfinite(hi) else "inf)")
                      + f" or its phase by {dpm:.1f} deg, simultaneously (worst at {wbest:.4g} rad/s)")


# --------------------------------------------------------------------------------------------
# Plot


def plot_actuator_margins(loops: ActuatorLoops, *, ax=None):
    """Bar chart of the upward gain margin (dB) per actuator, loop at a time; returns the figure.

    Bars without a finite margin are drawn to the top and labelled; an
    unstable loop gets a note and no bars.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7.0, 3.4), layout="constrained")
    fig = ax.figure
    labels = [a.removeprefix("theta_ref_").removeprefix("psi_ref_") for a in loops.actuators]
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right")
    ax.set_ylabel("gain margin, dB")
    ax.set_title("Loop at a time at each actuator (other loops closed)")
    if not loops.stable:
        ax.text(0.5, 0.5, "closed loop unstable: no margins", ha="center", va="center", transform=ax.transAxes)
        ax.set_yticks([])
        return fig
    gm = np.array([c.gain_margin_db for c in loops.channels])
    finite = np.isfinite(gm)
    # Unbounded margins get a grey bar to the top of the finite ones, labelled as such.
    top = max(float(np.max(gm[finite])) * 1.15 if finite.any() else 40.0, 1.0)
    heights = np.where(finite, gm, top)
    bars = ax.bar(range(len(labels)), heights, color=["C0" if f else "0.8" for f in finite])
    for k, (bar, c) in enumerate(zip(bars, loops.channels)):
        if not finite[k]:
            text = "no limit" if gm[k] == math.inf else "no margin"
        elif math.isfinite(c.phase_margin_deg):
            text = f"{gm[k]:.1f}\nPM {c.phase_margin_deg:.0f}°"
        else:  # |L| < 1 everywhere: no phase margin to show
            text = f"{gm[k]:.1f}"
        ax.annotate(text, (bar.get_x() + bar.get_width() / 2, bar.get_height()), ha="center", va="bottom",
                    fontsize=7, xytext=(0, 2), textcoords="offset points")
    if loops.disk is not None:
        dgm = loops.disk.gain_margin_db
        ax.axhline(dgm if math.isfinite(dgm) else top, color="C3", ls="--",
                   label="multiloop disk margin, all gains at once: "
                   + (f"±{dgm:.2f} dB" if math.isfinite(dgm) else "any gain increase"))
        ax.legend(loc="upper left", fontsize=8)
    ax.set_ylim(0, top * 1.2)
    return fig
