"""The paper's attitude controller (Section 4), as CasADi expressions.

Data flow, one sample at 1 kHz: attitude error -> torque command (Eq. 18,
:mod:`.attitude`, :func:`pd_torque`) -> rotor speeds for yaw and reference CoG
(Eq. 19, :mod:`.reference_cog`, :func:`reference_cog`) -> leg angles (Eqs.
15-17, :func:`rule_allocation`, or any other allocation with the same
signature, such as :class:`NlpAllocation`; the :mod:`.allocation` subpackage)
-> servo references. :func:`build_controller` (:mod:`.sampled`) wires them
together into the sampled controller, one CasADi Function.

The allocation's reachable CoG set (:func:`exact_reachable_set`), the
classification of a flight's misses (:func:`classify_allocation`) and its
check against IPOPT (:func:`verify_allocation`) are in :mod:`.allocation`.
"""

from .allocation import (AllocationOptions, NlpAllocation, classify_allocation, exact_reachable_set, rule_allocation,
                         verify_allocation)
from .attitude import pd_torque
from .reference_cog import reference_cog
from .sampled import build_controller

__all__ = [
    "AllocationOptions",
    "NlpAllocation",
    "build_controller",
    "classify_allocation",
    "exact_reachable_set",
    "pd_torque",
    "reference_cog",
    "rule_allocation",
    "verify_allocation",
]
