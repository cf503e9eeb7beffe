"""A case's identity: what it flies and which sample it is."""

from __future__ import annotations

from lavctl.exploration.cases import Case, FlightSpec


def test_equal_values_in_two_samples_are_two_cases():
    # Levels drawn at random, or a spec that varies nothing, give samples with equal values: each is a trial
    # of its own and must keep its own row (review of issue 16: they used to collapse into one case).
    flight = FlightSpec("pattern 1", (0.0872664626, 0.0, 0.0), 1.0)
    a, b = Case(flight, (("body.mass", 0.5),), sample=0), Case(flight, (("body.mass", 0.5),), sample=1)
    assert a.key != b.key
    assert a.key == Case(flight, (("body.mass", 0.5),), sample=0).key  # stable: resume finds it again
    assert a.key != Case(flight, (("body.mass", 0.5 + 2**-50),), sample=0).key  # exact: no rounding collision
    assert a.key != Case(flight, (("body.mass", 0.5),), gain_set="tuned", sample=0).key
    assert len(a.key) == 16 and int(a.key, 16) >= 0
