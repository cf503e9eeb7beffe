"""Checking a flight's allocation against IPOPT, sample by sample.

The closed loop allocates with the fast solver, compiled into its 1 kHz step.
:func:`verify_allocation` re-solves evenly spaced samples of
a flight with IPOPT (:meth:`.nlp.NlpAllocation.solve`, ``solver =
"ipopt"``) from the same previous angles the loop used, and compares: the
CoG each reached, the NLP's cost on the samples IPOPT finds reachable, and
which samples IPOPT finds out of reach beside the flight's own classification
by the exact reachable set (:meth:`lavctl.flight.FlightResult.classify_allocation`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .classify import MET, OUTSIDE, OUTSIDE_NOT_CONVERGED, classify_allocation
from .nlp import NlpAllocation, allocation_cost
from .reachable import exact_reachable_set

__all__ = ["COST_FLOOR", "AllocationVerification", "verify_allocation"]

#: Costs below this are compared as if they were this (rad^2-weighted: one
#: joint 30 urad from its nominal or previous angle), so that the relative cost
#: difference of two near-zero costs at hover does not divide by zero.
COST_FLOOR = 1e-9


@dataclass(frozen=True)
class AllocationVerification:
    """A flight's allocation beside IPOPT's on a subset of its samples.

    Attributes
    ----------
    indices : ndarray (N,) of int
        The samples re-solved.
    cog_flight, cog_ipopt : ndarray (N, 2)
        CoG of the flight's allocated angles and of IPOPT's, m.
    cost_flight, cost_ipopt : ndarray (N,)
        The NLP's cost of each (:func:`.nlp.allocation_cost`).
    ipopt_reachable : ndarray (N,) of bool
        IPOPT met the reference (residual under ``REACH_TOL_M``).
    ipopt_success : ndarray (N,) of bool
        IPOPT's own convergence status.
    flight_outside : ndarray (N,) of bool
        The flight's classification of the same samples: reference outside the
        exact reachable set (:func:`.classify.classify_allocation`).
    flight_met : ndarray (N,) of bool
        Samples where the flight's allocated CoG met the reference (within ``REACH_TOL_M``).
    ipopt_time_s : float
        Wall time of the IPOPT solves, s.
    """

    indices: np.ndarray
    cog_flight: np.ndarray
    cog_ipopt: np.ndarray
    cost_flight: np.ndarray
    cost_ipopt: np.ndarray
    ipopt_reachable: np.ndarray
    ipopt_success: np.ndarray
    flight_outside: np.ndarray
    flight_met: np.ndarray
    ipopt_time_s: float

    @property
    def cog_difference_m(self) -> np.ndarray:
        """``|cog_flight - cog_ipopt|`` per sample, m."""
        return np.linalg.norm(self.cog_flight - self.cog_ipopt, axis=1)

    @property
    def relative_cost_difference(self) -> np.ndarray:
        """``(cost_flight - cost_ipopt) / max(cost_ipopt, COST_FLOOR)``: positive where the flight's cost more."""
        return (self.cost_flight - self.cost_ipopt) / np.maximum(self.cost_ipopt, COST_FLOOR)

    @property
    def max_cog_difference_m(self) -> float:
        return float(self.cog_difference_m.max())

    def _largest_relative(self, on) -> float | None:
        rel = self.relative_cost_difference[on]
        return float(rel[np.argmax(np.abs(rel))]) if rel.size else None

    @property
    def max_relative_cost_difference(self) -> float | None:
        """The relative cost difference largest in size (sign kept) over the samples IPOPT reaches; None if none.

        Where the flight missed a reachable reference its angles do not meet the
        constraint, and may cost less than IPOPT's (a negative difference).
        """
        return self._largest_relative(self.ipopt_reachable)

    @property
    def max_relative_cost_difference_met(self) -> float | None:
        """The same over the samples both the flight and IPOPT met: the cost of the same CoG."""
        return self._largest_relative(self.ipopt_reachable & self.flight_met)

    @property
    def ipopt_outside_fraction(self) -> float:
        return float(np.mean(~self.ipopt_reachable))

    @property
    def flight_outside_fraction(self) -> float:
        return float(np.mean(self.flight_outside))

    def summary(self) -> str:
        """The check in words (what ``lavctl simulate --verify-allocation`` prints), three lines."""
        v = self.to_dict()

        def rel(value):
            return "none" if value is None else f"{value:+.2e}"

        def pct(fraction):
            return f"{100 * fraction:.1f} %"

        return "\n".join([
            f"IPOPT check of {v['samples']} samples ({v['ipopt_time_s']:.2f} s, {v['ipopt_failures']} not converged): "
            f"largest CoG difference {v['max_cog_difference_mm'] * 1e3:.3g} um",
            f"  largest relative cost difference, (flight - IPOPT) / IPOPT "
            f"(positive: the flight's angles cost more), on the "
            f"{v['ipopt_reachable_samples']} samples IPOPT reaches: {rel(v['max_relative_cost_difference'])}; "
            f"on the {v['flight_met_samples']} the flight met too: {rel(v['max_relative_cost_difference_met'])}",
            f"  reference outside: {pct(v['ipopt_outside_fraction'])} by IPOPT, "
            f"{pct(v['flight_outside_fraction'])} by the flight's classification (exact reachable set)",
        ])

    def to_dict(self) -> dict:
        return {
            "samples": int(self.indices.size),
            "max_cog_difference_mm": self.max_cog_difference_m * 1e3,
            "max_relative_cost_difference": self.max_relative_cost_difference,
            "max_relative_cost_difference_met": self.max_relative_cost_difference_met,
            "flight_met_samples": int(np.count_nonzero(self.flight_met & self.ipopt_reachable)),
            "cost_floor": COST_FLOOR,
            "ipopt_reachable_samples": int(np.count_nonzero(self.ipopt_reachable)),
            "ipopt_outside_fraction": self.ipopt_outside_fraction,
            "flight_outside_fraction": self.flight_outside_fraction,
            "ipopt_failures": int(np.count_nonzero(~self.ipopt_success)),
            "ipopt_time_s": self.ipopt_time_s,
        }


def verify_allocation(flight, samples: int, allocation: NlpAllocation | None = None) -> AllocationVerification:
    """Re-solve ``samples`` evenly spaced samples of a flight with IPOPT.

    Each sample ``k`` is solved for the flight's reference CoG ``cog_ref[k]``
    from the previous sample's allocated angles (``theta_ref[k - 1]``; the
    initial leg angles at ``k = 0``), as the closed loop did.

    Parameters
    ----------
    flight : lavctl.flight.FlightResult
    samples : int
        How many samples, at least 1 (all of them if the flight is shorter).
    allocation : NlpAllocation, optional
        Default the flight's own (``flight.nlp_allocation``).

    Returns
    -------
    AllocationVerification

    Raises
    ------
    ValueError
        If ``samples`` is not a positive integer, or there is no NLP allocation
        (a flight of the rules or of a custom function).
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    allocation = flight.nlp_allocation if allocation is None else allocation
    if not isinstance(allocation, NlpAllocation):
        raise ValueError(f"verifying the allocation needs an NLP allocation; this flight used {flight.allocation!r}")
    n = flight.t.size
    idx = np.unique(np.round(np.linspace(0, n - 1, min(int(samples), n))).astype(int))
    prev_all = np.vstack([flight.theta[:1], flight.theta_ref[:-1]])
    setup = allocation.setup
    cog_i, cost_i, reach_i, ok_i = [], [], [], []
    t0 = time.perf_counter()
    for k in idx:
        r = allocation.solve(flight.cog_ref[k], prev_all[k], solver="ipopt")
        cog_i.append(r.cog)
        cost_i.append(r.cost)
        reach_i.append(r.reachable)
        ok_i.append(r.success)
    elapsed = time.perf_counter() - t0
    cost_f = np.array([float(allocation_cost(ca.DM(flight.theta_ref[k]), ca.DM(prev_all[k]), setup)) for k in idx])
    # The flight's own classification of the same samples, by the exact reachable set.
    c = classify_allocation(exact_reachable_set(allocation), flight.cog_ref[idx], flight.cog_alloc[idx],
                            flight.alloc_failed[idx])
    outside = np.isin(c.labels, (OUTSIDE, OUTSIDE_NOT_CONVERGED))
    met = c.labels == MET
    return AllocationVerification(
        indices=idx, cog_flight=flight.cog_alloc[idx].copy(), cog_ipopt=np.array(cog_i), cost_flight=cost_f,
        cost_ipopt=np.array(cost_i), ipopt_reachable=np.array(reach_i), ipopt_success=np.array(ok_i),
        flight_outside=outside, flight_met=met, ipopt_time_s=elapsed,
    )
