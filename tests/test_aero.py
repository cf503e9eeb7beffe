"""The air's drag (the optional [aero] section): its wrench, its place in the plant, and the flight it changes.

The hardware model (models/prototype-hardware.toml) is the prototype with an [aero] section; the paper's
model has none, and its plant is unchanged (tests/test_table4.py's flights and these).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

import lavctl
from lavctl import TABLE4, ClosedLoop
from lavctl.dynamics.aero import aero_wrench, hub_positions
from lavctl.dynamics.plant import QUAT, THETA, V_B
from lavctl.dynamics.spatial import quat_to_rotation
from lavctl.dynamics.rotor import thrust
from lavctl.errors import ModelFileError
from lavctl.params import Aero


@pytest.fixture(scope="module")
def hardware():
    return lavctl.load_vehicle("prototype-hardware")


def _wrench(params, v_b, omega_b, psi):
    return np.asarray(ca.DM(aero_wrench(params, ca.DM(v_b), ca.DM(omega_b), ca.DM(psi))), dtype=float).ravel()


def test_the_wrench_is_the_drag_law(hardware):
    """Forward flight and a yaw turn, against the drag laws written out by hand."""
    p = hardware.params
    a = p.aero
    hubs = [np.asarray(h, dtype=float).ravel() for h in hub_positions(p)]
    psi = np.array([400.0, 380.0])
    # 2 m/s along body x: each hub's H-force -k psi v, and the body's -rho/2 CdA v^2.
    w = _wrench(p, [2.0, 0.0, 0.0], [0.0, 0.0, 0.0], psi)
    fx = -a.rotor_drag * psi * 2.0
    assert w[3] == pytest.approx(fx.sum() - 0.5 * a.air_density * a.body_drag_area_x * 4.0, rel=1e-14)
    assert w[4] == 0.0 and w[5] == 0.0
    # The hubs sit off the CoG in z: their drag pitches the vehicle, r x F = (0, z Fx, 0).
    assert w[1] == pytest.approx(sum(h[2] * f for h, f in zip(hubs, fx)), rel=1e-14)
    # 1 rad/s of yaw: the hubs move sideways at x_k, a yaw damping of -k sum(psi x^2).
    w = _wrench(p, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], psi)
    assert w[2] == pytest.approx(-a.rotor_drag * sum(q * h[0] ** 2 for q, h in zip(psi, hubs)), rel=1e-14)
    # Falling at 3 m/s: only the body's z drag, upward.
    w = _wrench(p, [0.0, 0.0, -3.0], [0.0, 0.0, 0.0], psi)
    assert w[5] == pytest.approx(0.5 * a.air_density * a.body_drag_area_z * 9.0, rel=1e-14)


def test_zero_drag_flies_the_papers_flight_bit_for_bit(vehicle):
    """An [aero] section of zeros adds only zeros: the same flight as the paper's model, to the bit."""
    zero = Aero(air_density=1.2, rotor_drag=0.0, body_drag_area_x=0.0, body_drag_area_y=0.0, body_drag_area_z=0.0)
    still = lavctl.Vehicle(dataclasses.replace(vehicle.params, aero=zero))
    ref = np.radians(TABLE4[4])
    ours = ClosedLoop(still).fly(ref, 2.0)
    papers = ClosedLoop(vehicle).fly(ref, 2.0)
    assert np.array_equal(ours.attitude, papers.attitude) and np.array_equal(ours.theta, papers.theta)


@pytest.fixture(scope="module")
def pattern4(hardware):
    return ClosedLoop(hardware).fly(np.radians(TABLE4[4]), 30.0)


def test_a_tilted_hover_reaches_a_terminal_speed(pattern4):
    """Pattern 4 (20 deg of pitch) on the hardware model: the ground speed levels off near 6.8 m/s.

    Without drag it grows without bound (80 m/s at 30 s, 16 m/s more every 5 s); with it, it gains under
    0.2 m/s in the last 5 s.
    """
    ground = []
    for s in pattern4.states[::5000]:
        rot = np.asarray(quat_to_rotation(s[QUAT]), dtype=float)
        ground.append(float(np.linalg.norm((rot @ s[V_B])[:2])))
    ground.append(float(np.linalg.norm((np.asarray(quat_to_rotation(pattern4.states[-1][QUAT]), dtype=float)
                                        @ pattern4.states[-1][V_B])[:2])))
    assert 5.0 < ground[-1] < 8.0
    assert ground[-1] - ground[-2] < 0.2


def test_the_momentum_the_air_takes_is_its_drag(hardware, pattern4):
    """Linear momentum over 10 s of pattern 4: its change is the time integral of thrust, weight and drag.

    Momentum from the multibody model (every body's), forces from the rotors' thrust law and the aero
    wrench at each 1 ms sample, integrated by the trapezoid rule: agreement to its O(h^2) error, 1e-4 of
    the momentum gained. A drag term entering the plant other than as the wrench says would break it.
    """
    from lavctl.dynamics.multibody import build_multibody

    p = hardware.params
    mb = build_multibody(p)
    n = 10_000
    states = pattern4.states[: n + 1]
    forces = np.empty((n + 1, 3))
    h = np.empty((n + 1, 3))
    for i, x in enumerate(states):
        rot = np.asarray(quat_to_rotation(x[QUAT]), dtype=float)
        psi, nu = x[29:31], x[15:31]
        f_b = np.array([0.0, 0.0, sum(float(thrust(p.rotor, q)) for q in psi)])
        f_b += _wrench(p, x[V_B], x[15:18], psi)[3:]
        forces[i] = rot @ f_b - np.array([0.0, 0.0, p.total_mass * p.environment.gravity])
        h[i] = np.asarray(mb.momentum(x[QUAT], x[THETA], nu)[0], dtype=float).ravel()
    dt = pattern4.dt
    impulse = dt * (forces[1:] + forces[:-1]).sum(axis=0) / 2
    gained = h[-1] - h[0]
    assert np.max(np.abs(gained - impulse)) < 1e-4 * np.max(np.abs(gained))


def test_an_aero_section_is_checked_like_any_other(model_copy):
    """A missing or unknown key, or a negative drag, in [aero] is refused naming the key."""
    path = model_copy()
    text = path.read_text(encoding="utf-8")
    section = ("\n[aero]\nair_density = { value = 1.2, unit = \"kg/m^3\", source = \"x\" }\n"
               "rotor_drag = { value = 4e-4, unit = \"N*s^2/m\", source = \"x\" }\n"
               "body_drag_area_x = { value = 0.01, unit = \"m^2\", source = \"x\" }\n"
               "body_drag_area_y = { value = 0.01, unit = \"m^2\", source = \"x\" }\n")
    path.write_text(text + section)
    with pytest.raises(ModelFileError, match=r"aero\.body_drag_area_z.*missing"):
        lavctl.load_params(path)
    path.write_text(text + section + "body_drag_area_z = { value = 0.01, unit = \"m^2\", source = \"x\" }\n"
                    "wind = { value = 1, unit = \"m/s\", source = \"x\" }\n")
    with pytest.raises(ModelFileError, match=r"aero\.wind.*unknown key"):
        lavctl.load_params(path)
    path.write_text(text + section.replace("value = 4e-4", "value = -4e-4")
                    + "body_drag_area_z = { value = 0.01, unit = \"m^2\", source = \"x\" }\n")
    with pytest.raises(ModelFileError, match=r"aero\.rotor_drag"):
        lavctl.load_params(path)


def test_a_model_on_a_built_in_base_takes_its_values_and_overrides_them(tmp_path):
    """vehicle.base: the built-in model's sections, this file's entries laid over them; a wrong base refused."""
    path = tmp_path / "heavier.toml"
    path.write_text('[vehicle]\nname = "heavier"\ndescription = "d"\nbase = "prototype"\n\n'
                    '[body]\nmass = { value = 600, unit = "g", source = "weighed" }\n')
    p = lavctl.load_params(path)
    base = lavctl.load_params(lavctl.vehicle.resolve_model_path("prototype"))
    assert p.body.mass == 0.6 and p.body.inertia_xx == base.body.inertia_xx and p.rotor == base.rotor
    assert p.record("body.mass").source == "weighed" and p.aero is None
    path.write_text('[vehicle]\nname = "x"\ndescription = "d"\nbase = "prototyp"\n')
    with pytest.raises(ModelFileError, match=r"vehicle\.base.*must name a built-in model \(prototype"):
        lavctl.load_params(path)
