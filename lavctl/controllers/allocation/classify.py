"""Why a flight's allocated CoG missed its reference, decided by the exact reachable set.

:func:`classify_allocation` labels every sample of a flight (met, outside the
reachable set, not converged, ...; :data:`ALLOCATION_LABELS`) by looking up the
missed samples in the allocation's :class:`~.reachable.ReachableRegion`;
:class:`AllocationClassification` holds the labels and the figures a summary
reports (:meth:`lavctl.flight.FlightResult.allocation_summary`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .nlp import REACH_TOL_M

__all__ = [
    "ALLOCATION_LABELS",
    "INVALID",
    "MET",
    "NOT_CONVERGED",
    "OUTSIDE",
    "OUTSIDE_NOT_CONVERGED",
    "AllocationClassification",
    "classify_allocation",
]

#: Labels of :func:`classify_allocation`, by code.
ALLOCATION_LABELS: tuple[str, ...] = ("met", "outside", "outside_not_converged", "not_converged", "invalid")
MET, OUTSIDE, OUTSIDE_NOT_CONVERGED, NOT_CONVERGED, INVALID = range(len(ALLOCATION_LABELS))


@dataclass(frozen=True)
class AllocationClassification:
    """Why each sample's allocated CoG missed its reference, decided by the exact reachable set.

    Attributes
    ----------
    labels : ndarray (n,) of int
        Codes into :data:`ALLOCATION_LABELS`: ``met`` (the allocated CoG is within
        ``tol_m`` of the reference, which is therefore reachable); ``outside``
        (the reference is farther than ``tol_m`` from the reachable set and the
        allocation landed within ``tol_m`` of as close as it can get);
        ``outside_not_converged`` (outside, and the allocation landed more than
        ``tol_m`` farther than the nearest reachable point); ``not_converged``
        (the reference is reachable, the allocation missed it by more than
        ``tol_m``); ``invalid`` (a non-finite reference or allocated CoG).
    failed : ndarray (n,) of bool
        Where the allocation fell back to the last angles (``alloc_failed``); a
        sample is labelled independently of this flag.
    distance_m : ndarray (n,)
        Distance of the reference from the reachable set, m (0 where it was met,
        NaN where invalid).
    excess_m : ndarray (n,)
        How much farther the allocated CoG is from the reference than the nearest
        reachable point, m (the solver's miss beyond what the set allows).
    tol_m : float
    """

    labels: np.ndarray
    failed: np.ndarray
    distance_m: np.ndarray
    excess_m: np.ndarray
    tol_m: float

    def fraction(self, *labels: int) -> float:
        """Fraction of the samples with any of the given label codes."""
        return float(np.mean(np.isin(self.labels, labels))) if self.labels.size else 0.0

    def _largest(self, values, *labels) -> float:
        on = np.isin(self.labels, labels)
        return float(values[on].max()) if on.any() else 0.0

    @property
    def outside_fraction(self) -> float:
        """Samples whose reference is outside the reachable set (wherever the allocation landed)."""
        return self.fraction(OUTSIDE, OUTSIDE_NOT_CONVERGED)

    @property
    def not_converged_fraction(self) -> float:
        """Samples whose reference is reachable but was missed by more than ``tol_m``."""
        return self.fraction(NOT_CONVERGED)

    @property
    def outside_not_converged_fraction(self) -> float:
        """Outside samples where the allocation stopped more than ``tol_m`` short of the nearest point."""
        return self.fraction(OUTSIDE_NOT_CONVERGED)

    @property
    def failure_fraction(self) -> float:
        return float(np.mean(self.failed)) if self.failed.size else 0.0

    @property
    def max_outside_m(self) -> float:
        """Largest distance of an outside reference from the reachable set, m."""
        return self._largest(self.distance_m, OUTSIDE, OUTSIDE_NOT_CONVERGED)

    @property
    def max_not_converged_m(self) -> float:
        """Largest miss of a reachable reference (beyond the nearest point, which is within ``tol_m``), m."""
        return self._largest(self.excess_m, NOT_CONVERGED)

    @property
    def max_outside_not_converged_m(self) -> float:
        """Largest distance beyond the nearest reachable point where an outside reference was missed, m."""
        return self._largest(self.excess_m, OUTSIDE_NOT_CONVERGED)

    def to_dict(self) -> dict:
        return {
            "tol_mm": self.tol_m * 1e3,
            "outside_fraction": self.outside_fraction,
            "max_outside_mm": self.max_outside_m * 1e3,
            "not_converged_fraction": self.not_converged_fraction,
            "max_not_converged_mm": self.max_not_converged_m * 1e3,
            "outside_not_converged_fraction": self.outside_not_converged_fraction,
            "max_outside_not_converged_mm": self.max_outside_not_converged_m * 1e3,
            "failure_fraction": self.failure_fraction,
            "invalid_fraction": self.fraction(INVALID),
        }


def classify_allocation(region, cog_ref, cog_alloc, failed, tol_m: float = REACH_TOL_M) -> AllocationClassification:
    """Label every sample of a flight by why its allocated CoG missed the reference.

    Only the samples missed by more than ``tol_m`` are looked up in the
    region: a reference met within ``tol_m`` is reachable by witness (the
    allocated angles), so flights where the allocation meets its references
    cost no region queries.

    Parameters
    ----------
    region : lavctl.controllers.allocation.reachable.ReachableRegion
        The allocation's exact reachable set (:func:`lavctl.controllers.allocation.reachable.exact_reachable_set`).
    cog_ref, cog_alloc : array_like (n, 2)
        Reference CoG and the CoG of the allocated angles, m.
    failed : array_like (n,) of bool
    tol_m : float
        m; default :data:`lavctl.controllers.allocation.nlp.REACH_TOL_M`.

    Returns
    -------
    AllocationClassification
    """
    ref = np.asarray(cog_ref, dtype=float)
    alloc = np.asarray(cog_alloc, dtype=float)
    failed = np.asarray(failed, dtype=bool).reshape(-1)
    if ref.ndim != 2 or ref.shape[1] != 2 or alloc.shape != ref.shape or failed.shape != (ref.shape[0],):
        raise ValueError(f"cog_ref and cog_alloc must be (n, 2) and failed (n,), got {ref.shape}, {alloc.shape}, "
                         f"{failed.shape}")
    if not (math.isfinite(tol_m) and tol_m > 0):
        raise ValueError(f"tol_m must be a positive finite distance in m, got {tol_m!r}")
    n = ref.shape[0]
    miss = np.linalg.norm(alloc - ref, axis=1)
    valid = np.isfinite(miss)
    labels = np.full(n, MET, dtype=np.int8)
    labels[~valid] = INVALID
    distance = np.where(valid, 0.0, np.nan)
    excess = np.where(valid, miss, np.nan)
    ask = np.flatnonzero(valid & (miss > tol_m))
    if ask.size:
        dist, _ = region.nearest(ref[ask])
        distance[ask] = dist
        excess[ask] = miss[ask] - dist
        outside = dist > tol_m
        labels[ask] = np.where(outside, np.where(excess[ask] > tol_m, OUTSIDE_NOT_CONVERGED, OUTSIDE), NOT_CONVERGED)
    return AllocationClassification(labels, failed.copy(), distance, excess, float(tol_m))
