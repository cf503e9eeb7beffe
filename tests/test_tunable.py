"""Plant parameters as run-time inputs: names, values, and the same physics as values compiled in."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from lavctl import LavctlError
from lavctl.bounds import model_range

from lavctl.dynamics.plant import N_STATES, build_plant
from lavctl.dynamics.tunable import (TUNABLE_PARAMETERS, nominal_value, symbolic_params, value_vector,
                                     with_values)


def test_every_tunable_name_reads_and_writes_its_field(vehicle):
    p = vehicle.params
    assert len(TUNABLE_PARAMETERS) == len(set(TUNABLE_PARAMETERS)) == 60
    for name in TUNABLE_PARAMETERS:
        value = nominal_value(p, name)
        new = value * 1.5 + 1e-3 * model_range(name).upper  # another value, inside the parameter's range
        assert nominal_value(with_values(p, {name: new}), name) == new
    assert nominal_value(p, "body.cog_offset_z") == 0.0  # plant-only, never in a model file
    with pytest.raises(LavctlError, match="'body.colour' is no tunable parameter"):
        with_values(p, {"body.colour": 1.0})
    with pytest.raises(LavctlError, match="'leg.hip_x' is no tunable parameter"):
        nominal_value(p, "leg.hip_x")  # geometry is compiled in: not tunable


def test_the_plant_with_symbolic_parameters_computes_what_it_computes_with_numbers(vehicle):
    # The same rates (Eqs. 1-10 through the multibody) at random states, for random values of all
    # 60 parameters at once. Compiled in, CasADi folds constant products in another order, so they
    # agree to rounding: 1e-12 relative to the largest rate allows a thousand ulps.
    rng = np.random.default_rng(3)
    p = vehicle.params
    sym_params, p_sym = symbolic_params(p)
    x, u = ca.SX.sym("x", N_STATES), ca.SX.sym("u", 18)
    held, direction = ca.SX.sym("held", 8), ca.SX.sym("direction", 8)
    plant = build_plant(sym_params)
    rates = ca.Function("rates", [x, u, held, direction, p_sym], list(plant.rates(x, u, held, direction)))
    for trial in range(6):
        values = {n: nominal_value(p, n) * rng.uniform(0.8, 1.25) for n in TUNABLE_PARAMETERS}
        values.update({n: rng.uniform(-0.005, 0.005) for n in TUNABLE_PARAMETERS if "offset" in n})
        varied = with_values(p, values)
        numeric = build_plant(varied)
        xs = rng.normal(size=N_STATES)
        xs[3:7] /= np.linalg.norm(xs[3:7])
        us, h = rng.normal(size=18), (rng.uniform(size=8) < 0.5).astype(float)
        d = rng.choice([-1.0, 1.0], 8)
        a = [np.asarray(v).ravel() for v in rates(xs, us, h, d, value_vector(varied))]
        b = [np.asarray(v).ravel() for v in numeric.rates(xs, us, h, d)]
        for got, want in zip(a, b):
            assert np.max(np.abs(got - want)) <= 1e-12 * max(1.0, np.max(np.abs(want)))
        assert np.max(np.abs(a[0] - np.asarray(build_plant(p).rates(xs, us, h, d)[0]).ravel())) > 1e-3


def test_a_body_cog_offset_moves_the_vehicle_cog_by_its_share_of_the_mass(vehicle):
    from lavctl import Vehicle

    p = vehicle.params
    offset = np.array([0.004, -0.002, 0.003])
    moved = Vehicle(with_values(p, dict(zip(("body.cog_offset_x", "body.cog_offset_y", "body.cog_offset_z"),
                                            offset))))
    theta = np.zeros((2, 4))
    # First moment: the body's mass times its offset, over the whole mass (exact but for rounding).
    shift = moved.cog(theta) - vehicle.cog(theta)
    np.testing.assert_allclose(shift, p.body.mass * offset / p.total_mass, rtol=1e-12, atol=1e-15)


def test_the_hover_trim_follows_the_moment_balance_about_the_moved_cog(vehicle):
    from lavctl import ClosedLoop

    p = vehicle.params
    loop = ClosedLoop(vehicle, allocation="rule", compile=False)
    dx = 0.005
    trim = loop.hover(with_values(p, {"body.cog_offset_x": dx, "body.mass": p.body.mass * 1.2}))
    mass = p.body.mass * 1.2 + 4 * p.leg.mass
    gx = vehicle.cog(np.zeros((2, 4)))[0] * p.total_mass / mass + p.body.mass * 1.2 * dx / mass
    weight = mass * p.environment.gravity
    xf, xr = p.rotor.front.x - gx, p.rotor.rear.x - gx
    # T_f + T_r = W and T_f x_f + T_r x_r = 0, solved by hand; then Eq. (8) for the speed.
    np.testing.assert_allclose(trim["thrust"], [weight * -xr / (xf - xr), weight * xf / (xf - xr)], rtol=1e-12)
    np.testing.assert_allclose(trim["speed"], np.sqrt(trim["thrust"] / p.rotor.thrust_coefficient), rtol=1e-12)
    assert trim["thrust"][0] > trim["thrust"][1]  # the CoG moved forward: the front rotor carries more
