"""Symbolic models (CasADi): servo (Eqs. 1-6), rotor (Eqs. 7-10), CoG map (Eqs. 13-14).

Modules here build expressions and Functions from parameters; they never
evaluate numbers for the user. Numeric use goes through :mod:`lavctl.vehicle`.
"""
