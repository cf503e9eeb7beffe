"""Minimal realisations (lavctl.linear.realization): the reordered Schur forms, the orders, the response kept."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sl

from lavctl.linear.realization import CHECK_TOL, _reordered, minimal_realization


def test_reordering_one_schur_form_is_what_schur_sort_computes(rng):
    """The reduction reorders one decomposition per cluster (LAPACK trsen); scipy's ``schur(sort=)``
    decomposes and then runs the same trsen, so both give the same subspace basis to rounding
    (bit-equal with the same LAPACK; 1e-12 allows another build's blocking)."""
    a = rng.normal(size=(12, 12)) + 1j * rng.normal(size=(12, 12))

    def select(x):
        return x.real < 0

    t, q = sl.schur(a, output="complex")
    z, count = _reordered((t, q), [select(x) for x in np.diag(t)])
    _, z_ref, count_ref = sl.schur(a, output="complex", sort=select)
    assert count == count_ref and 0 < count < 12  # a real split, so the check can fail
    assert np.max(np.abs(z[:, :count] - z_ref[:, :count])) < 1e-12
    # The leading columns span an invariant subspace holding exactly the selected eigenvalues.
    block = z[:, :count].conj().T @ a @ z[:, :count]
    assert np.all(np.linalg.eigvals(block).real < 0)
    assert np.linalg.norm(a @ z[:, :count] - z[:, :count] @ block) < 1e-12 * np.linalg.norm(a)


@pytest.mark.parametrize("axis, order", [("pitch", 8), ("roll", 5), ("yaw", 10)])
def test_axis_plants_reduce_to_their_documented_order_with_the_response_kept(point, axis, order):
    """The torque-to-angle plants of the 37-state model: orders 8, 5, 10 (the module docstring), the
    response within CHECK_TOL at the reduction's own test frequencies and at 40 others."""
    plant = point.model.axis_plant(axis)
    r = minimal_realization(plant.A, plant.B[:, :1], plant.C[:1], plant.D[:1, :1])
    assert r.A.shape == (order, order)
    assert r.check_error <= CHECK_TOL
    w = np.geomspace(1e-2, 1e3, 40) * (1 + np.pi * 1e-4)
    full = np.array([(plant.C[:1] @ np.linalg.solve(1j * x * np.eye(plant.A.shape[0]) - plant.A, plant.B[:, :1])
                      + plant.D[:1, :1])[0, 0] for x in w])
    assert np.max(np.abs(r.response(w).ravel() - full) / np.abs(full)) < 1e-6
