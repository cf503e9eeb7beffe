"""The numeric field of a parameter object: its unit kind, its constraint and its words in one place.

The schema of the model file *is* the parameter dataclasses (:mod:`lavctl.params`,
:mod:`lavctl.hardware_sections`): each numeric field declares here its unit kind
(:mod:`lavctl.units`) and its constraint, which the loader checks.
"""

from __future__ import annotations

from dataclasses import field

__all__ = ["param"]


def param(kind: str, check: str = "any", doc: str = "", *, optional: bool = False, **default):
    """A numeric parameter field: ``kind`` names its unit kind, ``check`` its constraint.

    ``check`` is one of ``"any"``, ``"positive"``, ``"nonnegative"``, ``"spin"``,
    ``"count"`` (the loader's checks). ``default=value`` gives the Python constructor
    a default; the model file must still state the value (the loader is strict),
    unless ``optional``: a key its section may leave out, which then takes the default.
    """
    if optional and "default" not in default:
        raise ValueError("an optional parameter needs its default")
    return field(metadata={"kind": kind, "check": check, "doc": doc, "optional": optional}, **default)
