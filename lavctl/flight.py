"""The result of a closed-loop flight: its signals, metrics, allocation summary and CSV.

A :class:`FlightResult` is what :meth:`lavctl.closed_loop.ClosedLoop.fly` and
:func:`lavctl.closed_loop.simulate` return: the flight sampled at the control
rate, with its step metrics (:meth:`FlightResult.metrics`), actuator effort
(:meth:`FlightResult.actuator_metrics`), the allocation's outcome
(:meth:`FlightResult.allocation_summary`) and its columns and CSV file
(:meth:`FlightResult.columns`, :meth:`FlightResult.to_csv`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bounds import MIN_FLIGHT_PERIODS
from .conventions import AXES, JOINT_NAMES, ROTORS
from .controllers.allocation.classify import AllocationClassification, classify_allocation
from .controllers.allocation.nlp import REACH_TOL_M, NlpAllocation
from .dynamics.plant import THETA_DOT
from .errors import LavctlError
from .fileio import write_columns_csv
from .metrics import ActuatorMetrics, StepMetrics, actuator_metrics, metrics_table, step_metrics
from .params import VehicleParams

__all__ = ["DEFAULT_TAIL_S", "FlightResult"]

#: Default final window of the steady-state metrics, s.
DEFAULT_TAIL_S = 2.0


@dataclass(frozen=True)
class FlightResult:
    """A closed-loop flight, sampled at the control rate.

    Angles in rad, rates in rad/s (the ``columns`` and ``metrics`` views give
    degrees). Arrays have one row per sample ``t[k] = k * dt``.

    Attributes
    ----------
    t : ndarray (n,)
    reference : ndarray (3,)
        (pitch, roll, yaw) reference, rad.
    attitude, rates : ndarray (n, 3)
        Measured (pitch, roll, yaw) and their rates.
    theta, theta_ref : ndarray (n, 8)
        Leg angles and their servo references (yaw x 4, roll x 4).
    psi, psi_ref : ndarray (n, 2)
        Rotor speeds and references (front, rear), rad/s.
    cog, cog_ref : ndarray (n, 3), (n, 2)
        Actual CoG (body frame, m) and the controller's reference CoG (Eq. 19).
    cog_alloc : ndarray (n, 2)
        The CoG the allocated leg angles give (Eqs. 13-14), m: ``cog_ref``
        where the reference is within reach.
    alloc_failed : ndarray (n,) of bool
        Samples where the allocation failed and the last angles were kept.
    torque : ndarray (n, 3)
        Torque command (pitch, roll, yaw), N*m (Eq. 18).
    servo_voltage, servo_current : ndarray (n, 8)
    rotor_voltage : ndarray (n, 2), optional
        The rotor speed controllers' output at each sample, V.
    states : ndarray (n, 41)
        The full state (see :mod:`lavctl.dynamics.plant`).
    allocation : str
        Which allocation flew it.
    backend : str
        ``"compiled"``, or ``"casadi-vm"`` (with the reason when compiling failed).
    params : lavctl.params.VehicleParams, optional
        The vehicle flown: its servo resistances, supply voltages and joint
        limits are what :meth:`actuator_metrics` measures against.
    nlp_allocation : NlpAllocation, optional
        The NLP allocation that flew it (None for the rules or a custom
        function): its exact reachable set classifies the samples
        (:meth:`classify_allocation`).
    reference_samples : ndarray (n, 3), optional
        The reference at every sample, rad, for a flight of a reference
        trajectory (:meth:`lavctl.ClosedLoop.fly_trajectory`); None for a step.
    gyro : ndarray (n, 3), optional
        The body rates the gyro gave the flight software (after its low-pass), rad/s,
        for a model with an ``[imu]`` (:mod:`lavctl.sensing`); None otherwise.
    attitude_estimate : ndarray (n, 3), optional
        The attitude the controller used, rad, for a model with an ``[estimator]``;
        ``attitude`` is then the true one. None otherwise (the controller read the truth).
    """

    t: np.ndarray
    reference: np.ndarray
    attitude: np.ndarray
    rates: np.ndarray
    theta: np.ndarray
    theta_ref: np.ndarray
    psi: np.ndarray
    psi_ref: np.ndarray
    cog: np.ndarray
    cog_ref: np.ndarray
    torque: np.ndarray
    servo_voltage: np.ndarray
    servo_current: np.ndarray
    states: np.ndarray
    cog_alloc: np.ndarray
    alloc_failed: np.ndarray
    allocation: str = "nlp"
    reference_samples: np.ndarray | None = None
    backend: str = "casadi-vm"
    dt: float = field(default=1e-3)
    rotor_voltage: np.ndarray | None = None
    params: VehicleParams | None = None
    nlp_allocation: NlpAllocation | None = field(default=None, repr=False, compare=False)
    gyro: np.ndarray | None = None
    attitude_estimate: np.ndarray | None = None

    def __repr__(self) -> str:
        # The arrays run to tens of thousands of numbers: a repr says what the flight was and where it ended.
        ref = ", ".join(f"{a} {v:g}" for a, v in zip(("pitch", "roll", "yaw"), np.degrees(self.reference)))
        end = ", ".join(f"{a} {v:+.3f}" for a, v in zip(("pitch", "roll", "yaw"), np.degrees(self.attitude[-1])))
        return (f"<FlightResult: {self.t.size} samples over {self.t.size * self.dt:g} s at dt = {self.dt:g} s; "
                f"reference {ref} deg; final {end} deg; allocation {self.allocation} ({self.backend})>")

    @property
    def theta_dot(self) -> np.ndarray:
        """Joint rates (n, 8), rad/s; exactly 0 where a joint is held at rest."""
        return self.states[:, THETA_DOT]

    def default_tail_s(self) -> float:
        """The steady-state window: 2 s (:data:`DEFAULT_TAIL_S`), at most a quarter of the flight."""
        return min(DEFAULT_TAIL_S, 0.25 * float(self.t[-1] - self.t[0]))

    def metrics(self, *, tail_s: float | None = None) -> dict[str, StepMetrics]:
        """Step metrics of every axis with a non-zero reference (degrees, seconds).

        A yaw reference counts as its equivalent within 180 deg of the start
        (350 deg is the -10 deg the vehicle flies to).

        ``tail_s`` is the final window of the steady-state figures; default 2 s
        (two periods of the slowest stick-slip cycle seen, about 1 Hz), at most a
        quarter of the flight.
        """
        if self.t.size < MIN_FLIGHT_PERIODS:  # a degenerate flight: no step to measure in it
            raise LavctlError(f"a flight of {self.t.size} control period(s) is too short to measure a step "
                              f"(at least {MIN_FLIGHT_PERIODS}, as simulate takes)")
        if tail_s is None:
            tail_s = self.default_tail_s()
        deg = np.degrees(self.attitude)
        ref = np.degrees(np.asarray(self.reference, dtype=float))
        # Yaw is flown the short way round (the controller wraps its error, and the attitude
        # here is unwrapped): the target is the reference's equivalent nearest the start.
        ref[2] = deg[0, 2] + (ref[2] - deg[0, 2] + 180.0) % 360.0 - 180.0
        out = {}
        for k, axis in enumerate(AXES):
            if self.reference[k] == 0:
                continue
            others = [(deg[:, j], ref[j]) for j in range(3) if j != k]
            out[axis] = step_metrics(self.t, deg[:, k], ref[k], others, tail_s=tail_s)
        return out

    def actuator_metrics(self, *, tail_s: float | None = None) -> ActuatorMetrics:
        """Servo and rotor effort over the steady-state window (:func:`lavctl.metrics.actuator_metrics`).

        ``tail_s`` defaults to the window of :meth:`metrics`; whole-flight peaks come with it.

        Raises
        ------
        ValueError
            If the result does not carry the vehicle's parameters (``params``).
        """
        if self.params is None:
            raise ValueError("actuator_metrics needs the FlightResult's params (the vehicle flown)")
        p = self.params
        servos = [p.servo.yaw] * 4 + [p.servo.roll] * 4
        leg = p.leg
        rotor = {} if self.rotor_voltage is None else {
            "psi": self.psi, "rotor_voltage": self.rotor_voltage, "rotor_supply_voltage": p.rotor.supply_voltage}
        return actuator_metrics(
            self.t, self.theta, self.theta_dot, self.servo_current, self.servo_voltage,
            resistance=[s.resistance for s in servos], supply_voltage=[s.supply_voltage for s in servos],
            lower_limit=[leg.yaw_min] * 4 + [leg.roll_min] * 4, upper_limit=[leg.yaw_max] * 4 + [leg.roll_max] * 4,
            tail_s=self.default_tail_s() if tail_s is None else tail_s, **rotor,
        )

    def classify_allocation(self, tol_m: float = REACH_TOL_M) -> AllocationClassification | None:
        """Each sample's allocation outcome (:func:`classify_allocation`), or None without an NLP allocation.

        The allocation's exact reachable set is built on the first call (well
        under a second; then cached per allocation).
        """
        if self.nlp_allocation is None:
            return None
        from .controllers.allocation.reachable import exact_reachable_set

        region = exact_reachable_set(self.nlp_allocation)
        return classify_allocation(region, self.cog_ref, self.cog_alloc, self.alloc_failed, tol_m)

    def axis_summary(self, axis: str, tail_s: float) -> str:
        """One axis's step and the actuators' effort over the last ``tail_s`` s, in words (three lines).

        What ``lavctl tune`` prints of each gain set's flight: rise, settling and
        overshoot, the tail's residual oscillation and largest error, the worst
        servo's current and time at its voltage limit, and the saturation verdict.
        """
        def seconds(value: float, missing: str) -> str:
            return missing if math.isnan(value) else f"{value:.3f} s"

        m = self.metrics(tail_s=tail_s)[axis]
        act = self.actuator_metrics(tail_s=tail_s)
        s = act.worst_servo()
        rate = ("no reversals counted (one sample)" if math.isnan(s.reversals_per_s)
                else f"{s.reversals_per_s:.1f} reversals/s")
        return "\n".join([
            f"flight: rise {seconds(m.rise_time_s, 'not reached')}, "
            f"settling {seconds(m.settling_time_s, 'not reached')},"
            f" overshoot {m.overshoot_pct:.2f} %; over the last {tail_s:.3g} s: residual oscillation "
            f"{m.residual_oscillation_deg:.3f} deg peak to peak, largest error {m.max_tail_error_deg:.3f} deg",
            f"effort over the last {act.window_s:.3g} s: worst servo {s.name} {s.rms_current_A:.3f} A RMS, "
            f"at the voltage limit {100 * s.voltage_limit_fraction:.1f} % of the time, {rate}",
            f"{act.saturation().message}",
        ])

    def metrics_table(self, *, tail_s: float | None = None) -> str:
        """:meth:`metrics` as a text table (:func:`lavctl.metrics.metrics_table`); "" without a step."""
        return metrics_table(self.metrics(tail_s=tail_s))

    def allocation_text(self) -> str:
        """:meth:`allocation_summary` in words, one line per outcome class (mm and %)."""
        summary = self.allocation_summary()

        def pct(fraction: float) -> str:
            return f"{100 * fraction:.1f} %"

        if summary.get("outside_fraction") is None:
            return "\n".join([
                f"reference CoG: {summary['classification']}; the allocated CoG missed it in "
                f"{pct(summary['miss_fraction'])} of samples (by up to {summary['max_shortfall_mm']:.3f} mm)",
                f"allocation failures: {pct(summary['failure_fraction'])} of samples ({summary['failures']})"])
        tol = summary["tol_mm"]
        return "\n".join([
            f"reference CoG outside the reachable set: {pct(summary['outside_fraction'])} of samples "
            f"(farthest {summary['max_outside_mm']:.3f} mm out; tolerance {tol * 1e3:.2f} um)",
            f"allocation not converged (reference reachable, missed): {pct(summary['not_converged_fraction'])} of "
            f"samples (largest miss {summary['max_not_converged_mm']:.3f} mm); outside and short of the nearest "
            f"reachable CoG: {pct(summary['outside_not_converged_fraction'])} "
            f"(by up to {summary['max_outside_not_converged_mm']:.3f} mm)",
            f"allocation failures: {pct(summary['failure_fraction'])} of samples ({summary['failures']})",
        ])

    def allocation_summary(self) -> dict:
        """How often, why and by how much the allocated CoG missed the reference.

        Returns
        -------
        dict
            ``allocation``; ``failures`` (samples where the allocation fell back to
            the last angles) and ``failure_fraction``; ``miss_fraction`` (allocated
            CoG more than :data:`REACH_TOL_M` from the reference, whatever the
            reason) and ``max_shortfall_mm`` (the largest such miss);
            ``classification``. For an NLP allocation, decided by its exact
            reachable set (:meth:`classify_allocation`): ``outside_fraction``
            and ``max_outside_mm`` (references out of reach, and how far),
            ``not_converged_fraction`` and ``max_not_converged_mm`` (reachable
            references missed), ``outside_not_converged_fraction`` and
            ``max_outside_not_converged_mm`` (out of reach, and the allocation
            stopped short of the nearest point), and ``unreachable_fraction`` =
            ``outside_fraction``. Without one (the rules, a custom function)
            ``classification`` says so, those keys are None and
            ``unreachable_fraction`` is the ``miss_fraction``; so too where the exact
            set cannot be built (:func:`~lavctl.controllers.allocation.reachable.exact_reachable_set`'s
            ValueError, whose reason ``classification`` gives): what the set's
            solver could not finish is not called a miss of the vehicle.
        """
        short = np.linalg.norm(self.cog_alloc - self.cog_ref, axis=1)
        summary = {
            "allocation": self.allocation,
            "failures": int(np.count_nonzero(self.alloc_failed)),
            "failure_fraction": float(np.mean(self.alloc_failed)),
            "miss_fraction": float(np.mean(short > REACH_TOL_M)),
            "max_shortfall_mm": float(np.nanmax(short) * 1e3) if np.isfinite(short).any() else float("nan"),
        }
        try:
            c = self.classify_allocation()
            why = f"the {self.allocation!r} allocation has no exact reachable set (an NLP allocation has)"
        except ValueError as exc:  # options whose exact set the structure does not cover, or too much work
            c, why = None, str(exc)
        if c is None:
            keys = ("outside_fraction", "max_outside_mm", "not_converged_fraction", "max_not_converged_mm",
                    "outside_not_converged_fraction", "max_outside_not_converged_mm")
            summary.update({
                "classification": f"not available: {why}",
                "unreachable_fraction": summary["miss_fraction"],
                **{k: None for k in keys},
            })
            return summary
        figures = c.to_dict()
        summary.update({
            "classification": "exact reachable set",
            "unreachable_fraction": figures["outside_fraction"],
            **{k: v for k, v in figures.items() if k not in ("failure_fraction",)},
        })
        return summary

    def columns(self) -> dict[str, np.ndarray]:
        """Signals by name, each with its unit (degrees for angles)."""
        cols = {"t_s": self.t}
        for k, axis in enumerate(AXES):
            cols[f"{axis}_ref_deg"] = np.full(self.t.size, math.degrees(self.reference[k]))
            cols[f"{axis}_deg"] = np.degrees(self.attitude[:, k])
        for k, axis in enumerate(AXES):
            cols[f"{axis}_rate_deg_s"] = np.degrees(self.rates[:, k])
        for j, name in enumerate(JOINT_NAMES):
            cols[f"theta_{name}_deg"] = np.degrees(self.theta[:, j])
            cols[f"theta_ref_{name}_deg"] = np.degrees(self.theta_ref[:, j])
        for k, rotor in enumerate(ROTORS):
            cols[f"psi_{rotor}_rpm"] = self.psi[:, k] * 60 / (2 * math.pi)
            cols[f"psi_ref_{rotor}_rpm"] = self.psi_ref[:, k] * 60 / (2 * math.pi)
        for k, c in enumerate("xyz"):
            cols[f"cog_{c}_mm"] = self.cog[:, k] * 1e3
        for k, c in enumerate("xy"):
            cols[f"cog_ref_{c}_mm"] = self.cog_ref[:, k] * 1e3
        for k, c in enumerate("xy"):
            cols[f"cog_alloc_{c}_mm"] = self.cog_alloc[:, k] * 1e3
        cols["alloc_failed_flag"] = self.alloc_failed.astype(float)  # 1 where the last angles were kept
        for k, axis in enumerate(AXES):
            cols[f"torque_{axis}_N_m"] = self.torque[:, k]
        for j, name in enumerate(JOINT_NAMES):
            cols[f"voltage_{name}_V"] = self.servo_voltage[:, j]
            cols[f"current_{name}_A"] = self.servo_current[:, j]
        if self.rotor_voltage is not None:
            for k, rotor in enumerate(ROTORS):
                cols[f"voltage_rotor_{rotor}_V"] = self.rotor_voltage[:, k]
        if self.gyro is not None:
            for k, c in enumerate("xyz"):
                cols[f"gyro_{c}_deg_s"] = np.degrees(self.gyro[:, k])
        if self.attitude_estimate is not None:
            for k, axis in enumerate(AXES):
                cols[f"{axis}_estimate_deg"] = np.degrees(self.attitude_estimate[:, k])
        return cols

    def to_csv(self, path) -> Path:
        """Write one row per sample (header names each column with its unit), atomically."""
        return write_columns_csv(path, self.columns())
