"""CoG-to-leg-angle allocation: which leg angles put the CoG where the controller asks.

Two numbers (the reference CoG, G_x and G_y) cannot fix eight joint angles; an
allocation chooses them. The modules, in the order a reader meets them:

- :mod:`.rules`: the paper's rules of Eqs. (15)-(17) (:func:`rule_allocation`),
  and the fore-aft reach they leave for yaw (:func:`fore_aft_range`).
- :mod:`.nlp`: the allocation as an NLP (:class:`NlpAllocation`, configured by
  :class:`AllocationOptions`): IPOPT for checks, and a fast solver compiled into
  the 1 kHz loop.
- :mod:`.symmetric` and :mod:`.newton`: the fast solver's parts, the exact
  solution on the mirror-symmetric family (for the default options) and Newton
  polishing in the full joint space where the warm start is not symmetric.
- :mod:`.reachable`: the CoG set an allocation can reach, exact
  (:func:`exact_reachable_set`, a :class:`ReachableRegion`; its private geometry
  is in :mod:`._zonogons`) or along rays (:func:`nlp_reachable_set`,
  :func:`rule_reachable_set`), and the torque authority it gives
  (:func:`torque_authority`).
- :mod:`.classify`: why a flight's allocated CoG missed its reference, by the
  exact reachable set (:func:`classify_allocation`).
- :mod:`.verify`: a flight's allocation re-solved with IPOPT, sample by sample
  (:func:`verify_allocation`).

Any function with the allocation signature of
:func:`lavctl.controllers.sampled.build_controller` can stand in for these.
"""

from .classify import ALLOCATION_LABELS, AllocationClassification, classify_allocation
from .nlp import REACH_TOL_M, AllocationOptions, AllocationResult, NlpAllocation, allocation_cost, cog_of
from .reachable import (ReachableRegion, ReachableSet, exact_reachable_set, nlp_reachable_set, rule_reachable_set,
                        torque_authority)
from .rules import fore_aft_range, rule_allocation
from .verify import AllocationVerification, verify_allocation

__all__ = [
    "ALLOCATION_LABELS",
    "REACH_TOL_M",
    "AllocationClassification",
    "AllocationOptions",
    "AllocationResult",
    "AllocationVerification",
    "NlpAllocation",
    "ReachableRegion",
    "ReachableSet",
    "allocation_cost",
    "classify_allocation",
    "cog_of",
    "exact_reachable_set",
    "fore_aft_range",
    "nlp_reachable_set",
    "rule_allocation",
    "rule_reachable_set",
    "torque_authority",
    "verify_allocation",
]
