"""What a figure quoted in the docs claims: the value it rounds, to the digits it shows.

One rule for every check of a documented number (the report's markers, the model's, Table 4's, the stated
prints): the value must lie within half a unit in the figure's last digit, scientific notation's included.
"""

from __future__ import annotations


def decimals(shown: str) -> int:
    """Digits after the point of a figure as written (of its mantissa in scientific notation)."""
    mantissa = shown.lower().split("e")[0]
    return len(mantissa.split(".")[1]) if "." in mantissa else 0


def rounds_to(shown: str, value: float, *, exact_zero: bool = False) -> bool:
    """Whether ``value`` is what ``shown`` rounds: within half a unit in its last digit.

    ``exact_zero``: an integer 0 claims exactly 0 (to 1e-12) rather than 0 +- 0.5.
    """
    s = shown.lower()
    if exact_zero and float(s) == 0 and "." not in s:
        return abs(value) <= 1e-12
    scale = 10.0 ** int(s.split("e")[1]) if "e" in s else 1.0
    return abs(float(s) - value) <= 0.5 * 10.0 ** -decimals(s) * scale * (1 + 1e-9)
