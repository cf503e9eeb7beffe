"""The paper's attitude controller (Section 4), as CasADi expressions.

Data flow, one sample at 1 kHz: attitude error -> torque command (Eq. 18,
:mod:`.attitude`) -> rotor speeds for yaw and reference CoG (Eq. 19,
:mod:`.reference_cog`) -> leg angles (Eqs. 15-17, :mod:`.allocation_rules`, or
any other allocation with the same signature) -> servo references.
:func:`lavctl.controllers.controller.build_controller` wires them together.
"""
