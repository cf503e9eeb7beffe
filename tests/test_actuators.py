"""Loops broken at the actuators: known SISO answers, root scans, python-control, simulated noise."""

from __future__ import annotations

import dataclasses
import json
import math

import control
import numpy as np
import pytest
from scipy import linalg

from lavctl.linear import LinearModel
from lavctl.linear import actuators as act
from lavctl.linear.command_noise import command_noise, noise_transfer
from lavctl.linear.actuators import (ACTUATORS, actuator_loops, channel_loop, frequency_grid,
                                     input_loop, plot_actuator_margins)

DT = 1e-3
INERTIA = (0.06, 0.08, 0.1)  # pitch, roll, yaw, kg*m^2
# (kp, kd, tf) per axis: the rate filter travels with the gains (tf 0: none).
GAINS = {"pitch": (1.0, 1.0, 0.0), "roll": (2.0, 0.8, 0.0), "yaw": (0.5, 1.5, 0.0)}


def with_filter(tf):
    """GAINS with the same rate-filter time constant ``tf`` (s) on every axis."""
    return {a: (kp, kd, tf) for a, (kp, kd, _) in GAINS.items()}


def decoupled_model(split_pitch=False):
    """Three decoupled rigid axes (double integrators), stand-in for a LinearModel.

    Pitch is driven by actuator 0 (and, with ``split_pitch``, half by each of
    actuators 0 and 1), roll by actuator 4, yaw by the front rotor (16); the
    other actuators do nothing.
    """
    a = np.zeros((6, 6))
    a[0:3, 3:6] = np.eye(3)
    b = np.zeros((6, 18))
    tmap = np.zeros((18, 3))
    for axis, inputs in ((0, [0, 1] if split_pitch else [0]), (1, [4]), (2, [16])):
        for i in inputs:
            b[3 + axis, i] = 1.0 / INERTIA[axis]
            tmap[i, axis] = 1.0 / len(inputs)
    # A linear model with no trim behind it (op None): the actuator loops read only the rest.
    return LinearModel(sys=control.ss(a, b, np.eye(6), np.zeros((6, 18))), op=None, torque_map=tmap)


def siso_loop(axis, kp, kd):
    """The textbook sampled PD loop of one rigid axis: [kp, kd] P, built with python-control alone."""
    j = INERTIA[axis]
    plant = control.c2d(control.ss([[0, 1], [0, 0]], [[0], [1 / j]], np.eye(2), np.zeros((2, 1))), DT, "zoh")
    return control.series(plant, control.ss([], [], [], [[kp, kd]], dt=DT))


def analytic_loop(axis, kp, kd, tf, z):
    """The same loop in closed form, with the rate filter F(z) = (1 - a) z / (z - a).

    ZOH double integrator: angle T^2 (z + 1) / (2 J (z - 1)^2), rate T / (J (z - 1)).
    """
    j, a = INERTIA[axis], math.exp(-DT / tf)
    return kp * DT ** 2 * (z + 1) / (2 * j * (z - 1) ** 2) + kd * (1 - a) * z / (z - a) * DT / (j * (z - 1))


def root_scan_gain(ell, *, lo=1.0, hi=1e4):
    """Least gain factor k > lo that puts a pole of 1/(1 + k L) on or outside the unit circle (bisection)."""
    a, b, c, _ = (np.asarray(m) for m in (ell.A, ell.B, ell.C, ell.D))

    def unstable(k):
        return np.max(np.abs(np.linalg.eigvals(a - k * b @ c))) >= 1.0

    grid = np.geomspace(lo, hi, 400)
    bad = [k for k in grid[1:] if unstable(k)]
    if not bad:
        return math.inf
    top = bad[0]
    bottom = grid[np.flatnonzero(grid == top)[0] - 1]
    for _ in range(60):
        mid = math.sqrt(bottom * top)
        bottom, top = (bottom, mid) if unstable(mid) else (mid, top)
    return top


# --- the textbook case ----------------------------------------------------------------------


def test_a_decoupled_loop_at_its_actuator_has_the_siso_margins():
    loops = actuator_loops(decoupled_model(), GAINS, disk=False)
    assert loops.stable
    for axis, i in ((0, 0), (1, 4), (2, 8)):
        kp, kd, _ = GAINS[("pitch", "roll", "yaw")[axis]]
        c = loops.channels[i]
        # Analytic: at z = -1 the ZOH double integrator's angle path is 0 and its rate
        # path -T / (2 J), so L(-1) = -kd T / (2 J): GM = 2 J / (kd T). The Nyquist point
        # is evaluated exactly, so only rounding separates them.
        assert c.gain_margin == pytest.approx(2 * INERTIA[axis] / (kd * DT), rel=1e-9)
        assert c.gain_margin_rad_s == pytest.approx(math.pi / DT, rel=1e-12)
        # python-control's margins of the SISO loop, built with python-control alone, from the
        # roots of its (second-order) transfer function's polynomials, give the same crossover
        # and phase margin; both are roots, so the tolerance is the root-finders' (1e-6).
        _, pm, _, _, wc, _ = control.stability_margins(control.ss2tf(siso_loop(axis, kp, kd)), method="poly")
        assert c.crossover_rad_s == pytest.approx(wc, rel=1e-6)
        assert c.phase_margin_deg == pytest.approx(pm, abs=1e-4)
        assert c.delay_margin_s == pytest.approx(math.radians(pm) / wc, rel=1e-6)
        assert c.delay_margin_rad_s == pytest.approx(wc, rel=1e-6)  # one crossover: it sets both
        assert c.to_dict()["delay_margin_rad_s"] == c.delay_margin_rad_s
        # And a root scan of the gain finds the instability where the margin says (bisection to 1e-9).
        assert root_scan_gain(channel_loop(loops, i)) == pytest.approx(c.gain_margin, rel=1e-6)


def test_an_actuator_sharing_an_axis_sees_the_other_loop_closed():
    """Pitch split evenly over two actuators: breaking one, the other stays closed.

    Then L_0 = (L/2) / (1 + L/2), and k L_0 reaches -1 where (k + 1) L / 2 = -1:
    GM_0 = 2 GM - 1 with GM = 2 J / (kd T) the whole axis's margin (textbook, above).
    """
    loops = actuator_loops(decoupled_model(split_pitch=True), GAINS, disk=False)
    gm = 2 * INERTIA[0] / (GAINS["pitch"][1] * DT)
    for i in (0, 1):
        assert loops.channels[i].gain_margin == pytest.approx(2 * gm - 1, rel=1e-9)  # exact at z = -1
    w = np.array([0.3, 3.0, 300.0])
    z = np.exp(1j * w * DT)
    half = 0.5 * np.ravel(siso_loop(0, *GAINS["pitch"][:2])(z))
    # Two discretizations of the same plant: near the double pole at z = 1 (|z - 1| = 3e-4 at
    # 0.3 rad/s) their rounding is amplified by about 1 / |z - 1|^2, hence 1e-6.
    np.testing.assert_allclose(np.ravel(channel_loop(loops, 0)(z)), half / (1 + half), rtol=1e-6)


def test_an_actuator_that_drives_nothing_has_no_crossings_and_says_so():
    loops = actuator_loops(decoupled_model(), GAINS, disk=False)
    c = loops.channel(ACTUATORS[2])
    assert math.isinf(c.gain_margin) and c.lower_gain_margin == 0.0 and math.isnan(c.phase_margin_deg)
    d = c.to_dict()
    assert d["gain_margin"] is None and d["phase_margin_deg"] is None and "no phase crossing" in d["message"]
    json.dumps(loops.to_dict(), allow_nan=False)  # JSON-ready: None, never inf or nan


def test_the_derivative_filter_is_the_stated_first_order_lag():
    tf = 0.05  # long enough that its lag crosses -180 deg below Nyquist (at 573 rad/s)
    loops = actuator_loops(decoupled_model(), with_filter(tf), disk=False)
    z = np.exp(1j * np.array([0.1, 1.0, 50.0, 2000.0]) * DT)
    # Against the closed form: rounding only (the state-space evaluation is well conditioned).
    np.testing.assert_allclose(np.ravel(channel_loop(loops, 4)(z)), analytic_loop(1, *GAINS["roll"][:2], tf, z),
                               rtol=1e-9)
    c = loops.channels[4]
    # The filter's lag brings the phase crossing below Nyquist: found by bracketing and
    # Brent's method, checked against a root scan (bisection to 1e-9).
    assert c.gain_margin_rad_s < math.pi / DT * 0.99
    assert root_scan_gain(channel_loop(loops, 4)) == pytest.approx(c.gain_margin, rel=1e-6)


def test_the_multiloop_disk_margin_of_decoupled_loops_is_the_worst_siso_one():
    """With L diagonal, mu over a diagonal perturbation is the largest SISO |S - 1/2|."""
    loops = actuator_loops(decoupled_model(), GAINS)
    w = np.logspace(-2, math.log10(math.pi / DT * (1 - 1e-9)), 20000)
    siso = [control.disk_margins(siso_loop(axis, *GAINS[name][:2]), w)[0]
            for axis, name in enumerate(("pitch", "roll", "yaw"))]
    # Both minimise over grids: the reference's 20,000 points against lavctl's 600 refined
    # to a 41-point step around the worst; a smooth minimum leaves a 1e-4 difference at most.
    assert loops.disk.alpha == pytest.approx(min(siso), rel=1e-4)
    # Each loop-at-a-time disk margin is python-control's SISO disk margin of that loop (same grid).
    for i in (0, 4, 8):
        grid = frequency_grid(DT)
        assert loops.channels[i].disk_margin == pytest.approx(
            control.disk_margins(channel_loop(loops, i), grid)[0], rel=1e-9)
    lo, hi = loops.disk.gain_range
    assert lo * hi == pytest.approx(1.0)  # balanced disk: symmetric in dB
    assert loops.disk.alpha <= loops.disk.alpha_upper_bound * (1 + 1e-9)


# --- noise ----------------------------------------------------------------------------------


def simulated_commands_rms(loops, sigma, n_samples, rng, *, burn_in):
    """RMS of the actuator commands of the loop simulated sample by sample, noise on the measurements.

    The plant and the controller run as the two systems of the loop (``u = -K (y + n)``),
    not through :func:`noise_transfer`, from rest; the first ``burn_in`` samples, many
    times the slowest closed-loop time constant, are dropped.
    """
    ap, bp, cp, _ = (np.asarray(m) for m in (loops.plant.A, loops.plant.B, loops.plant.C, loops.plant.D))
    ak, bk, ck, dk = (np.asarray(m) for m in (loops.controller.A, loops.controller.B, loops.controller.C,
                                              loops.controller.D))
    xp, xk = np.zeros(ap.shape[0]), np.zeros(ak.shape[0])
    noise = rng.standard_normal((burn_in + n_samples, cp.shape[0])) * sigma
    u = np.empty((burn_in + n_samples, bp.shape[1]))
    for k in range(burn_in + n_samples):
        m = cp @ xp + noise[k]
        u[k] = -(ck @ xk + dk @ m)
        xk = ak @ xk + bk @ m
        xp = ap @ xp + bp @ u[k]
    return np.sqrt(np.mean(u[burn_in:] ** 2, axis=0))


def rms_standard_error(sys, sigma, out, n_samples, lags):
    """Standard error of the sample RMS of output ``out`` (zero-mean stationary Gaussian process).

    The sample variance of N correlated samples has variance (2/N) sum_tau gamma(tau)^2
    (Bartlett); gamma(0) = c W c' + d S d', gamma(tau) = c A^(tau-1) (A W c' + B S d'); the
    RMS's relative error is half the variance's.
    """
    a, b, c, d = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    s = np.diag(sigma ** 2)
    cov = linalg.solve_discrete_lyapunov(a, b @ s @ b.T)
    ci, di = c[out], d[out]
    g0 = ci @ cov @ ci + di @ s @ di
    v = a @ cov @ ci + b @ s @ di
    total = g0 ** 2
    for _ in range(lags):
        g = ci @ v
        total += 2 * g ** 2
        v = a @ v
    return 0.5 * math.sqrt(2 * total / n_samples) / g0


def test_h2_noise_equals_the_simulated_rms(rng):
    loops = actuator_loops(decoupled_model(), with_filter(0.005), disk=False)
    noise = command_noise(loops, gyro_noise_density_deg_s=0.005, angle_noise_density_deg=0.002)
    sigma = np.array([noise.angle_sample_std_rad] * 3 + [noise.rate_sample_std_rad_s] * 3)
    assert noise.rate_sample_std_rad_s == pytest.approx(math.radians(0.005) * math.sqrt(500.0))  # d sqrt(fs/2)
    n = 60000
    # Slowest closed-loop pole: yaw, 3 s (3,000 samples); 20,000 of burn-in leave 1e-6 of it.
    rms = simulated_commands_rms(loops, sigma, n, rng, burn_in=20000)
    predicted = np.concatenate([noise.servo_rms_rad, noise.rotor_rms_rad_s])
    sys = noise_transfer(loops)
    for out in (0, 4, 8):  # the three driven actuators
        # 60,000 seeded samples: the sample RMS scatters by its standard error (from the
        # process's own autocorrelation, above), 0.3 to 0.6 %; 4 standard errors fail by
        # chance once in 16,000, and a wrong density convention (sqrt(fs) for sqrt(fs/2))
        # would be 41 % off.
        se = rms_standard_error(sys, sigma, out, n, 5000)
        assert rms[out] == pytest.approx(predicted[out], rel=4 * se)
    # Torque commands: the actuators' here (the torque map is the identity on them).
    np.testing.assert_allclose(noise.torque_rms_N_m, predicted[[0, 4, 8]], rtol=1e-9)
    assert noise.servo_rms_rad[2] == 0.0  # an idle actuator gets no noise


def test_noise_densities_and_actuators_are_checked():
    loops = actuator_loops(decoupled_model(), GAINS, disk=False)
    with pytest.raises(ValueError, match="gyro_noise_density_deg_s"):
        command_noise(loops, gyro_noise_density_deg_s=-1.0)
    with pytest.raises(ValueError, match="angle_noise_density_deg"):
        command_noise(loops, angle_noise_density_deg=math.nan)
    with pytest.raises(ValueError, match="actuator must be one of"):
        loops.channel("XX_roll")
    with pytest.raises(ValueError, match="roll kd must be finite and non-negative"):
        actuator_loops(decoupled_model(), {**GAINS, "roll": (1.0, -0.1, 0.0)})
    with pytest.raises(ValueError, match="yaw tf must be finite and non-negative"):
        actuator_loops(decoupled_model(), {**GAINS, "yaw": (0.5, 1.5, -0.01)})
    with pytest.raises(ValueError, match="unknown axis 'heave'"):
        actuator_loops(decoupled_model(), {**GAINS, "heave": (1.0, 1.0, 0.0)})
    # The filter is part of the gains: a pair without it is refused, not read as "no filter".
    with pytest.raises(ValueError, match="kp, kd and tf"):
        actuator_loops(decoupled_model(), {**GAINS, "roll": (2.0, 0.8)})
    with pytest.raises(TypeError, match="derivative_filter_s"):
        actuator_loops(decoupled_model(), GAINS, derivative_filter_s=0.01)


# --- the vehicle ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def model(vehicle):
    from lavctl import linearize

    return linearize(vehicle)


def scaled_roll(gains, factor=0.1):
    """``gains`` with roll's kp and kd scaled by ``factor``; every rate filter kept."""
    return dataclasses.replace(gains, roll=dataclasses.replace(gains.roll, kp=factor * gains.roll.kp,
                                                               kd=factor * gains.roll.kd))


@pytest.fixture(scope="module")
def stable_loops(model, vehicle):
    return actuator_loops(model, scaled_roll(vehicle.params.gains))


def test_table3_loop_is_unstable_and_reports_no_margins(model, vehicle):
    import matplotlib

    matplotlib.use("Agg")
    loops = actuator_loops(model, vehicle.params.gains)
    assert not loops.stable and loops.channels == () and loops.disk is None
    # The unstable pole: real, beyond z = -1 (the Nyquist frequency), in the roll loop.
    worst = loops.poles[np.argmax(np.abs(loops.poles))]
    assert worst.real < -1 and abs(worst.imag) < 1e-9
    assert "unstable" in loops.message and "roll" in loops.message
    d = loops.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["channels"] == [] and d["disk_margin"] is None and d["unstable_poles"]
    with pytest.raises(ValueError, match="unstable"):
        command_noise(loops)
    fig = plot_actuator_margins(loops)
    assert "no margins" in " ".join(t.get_text() for t in fig.axes[0].texts)


def test_the_closed_loop_poles_equal_python_controls_feedback(stable_loops):
    cl = control.feedback(stable_loops.plant, stable_loops.controller)  # u = -K y, the same convention
    ours = np.sort_complex(stable_loops.poles)
    theirs = np.sort_complex(cl.poles())
    # Same eigenproblem, built two ways: eigenvalues agree to rounding (the slow yaw
    # pole sits 2e-4 inside the circle, far above that).
    np.testing.assert_allclose(ours, theirs, atol=1e-9)
    assert stable_loops.stable and stable_loops.spectral_radius < 1


def test_no_simultaneous_gain_change_inside_the_disk_destabilises(stable_loops):
    """The disk margin promises stability for all gains within its range at once: the
    worst real pattern found here (left yaw servos up, right ones down, by the same dB)
    must need more than that."""
    ap, bp, cp, _ = (np.asarray(m) for m in (stable_loops.plant.A, stable_loops.plant.B, stable_loops.plant.C,
                                              stable_loops.plant.D))
    ak, bk, ck, dk = (np.asarray(m) for m in (stable_loops.controller.A, stable_loops.controller.B,
                                              stable_loops.controller.C, stable_loops.controller.D))
    pattern = np.array([1, -1, 1, -1, 0, 0, 0, 0, 0, 0], dtype=float)

    def radius(db):
        g = np.diag(10 ** (db * pattern / 20))
        return np.max(np.abs(np.linalg.eigvals(np.block([[ap - bp @ g @ dk @ cp, -bp @ g @ ck], [bk @ cp, ak]]))))

    lo, hi = 0.0, 6.0
    assert radius(hi) >= 1 > radius(lo)
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if radius(mid) >= 1 else (mid, hi)
    assert hi >= stable_loops.disk.gain_margin_db
    # Loop at a time no single servo is this fragile: the MIMO margin is what shows it.
    assert min(c.gain_margin_db for c in stable_loops.channels) > hi


def test_vehicle_gain_margins_equal_a_root_scan(stable_loops):
    for i, c in enumerate(stable_loops.channels):
        # The criterion: the reported margin is where a root scan first puts a pole
        # outside the unit circle, within 1 % (the bisection resolves far finer).
        assert root_scan_gain(channel_loop(stable_loops, i)) == pytest.approx(c.gain_margin, rel=1e-2)
        # loop_margins' own cross-checks ran and agreed: the Nyquist count with the poles, and its
        # root scan (bisected to 1e-7) with the crossing's margin within its 1e-3 (else a message).
        assert c.margins.nyquist_agrees is True and "disagree" not in c.message


def test_rotor_and_roll_actuators_match_the_per_axis_loops(stable_loops, model, vehicle):
    """The rotors drive only yaw, and roll is decoupled at this pose: the actuator loop
    is the axis loop's share through that actuator over one plus the rest of the axis loop."""
    gains = scaled_roll(vehicle.params.gains)
    s = model.sys
    w = np.array([0.05, 0.5, 5.0, 50.0, 500.0, math.pi / DT])
    z = np.exp(1j * w * DT)

    def axis_loop(axis, rows):
        k = ("pitch", "roll", "yaw").index(axis)
        tmap = np.zeros((18, 1))
        tmap[rows, 0] = model.torque_map[rows, k]
        plant = control.c2d(control.ss(s.A, s.B @ tmap, s.C[[k, 3 + k]], np.zeros((2, 1))), DT, "zoh")
        g = getattr(gains, axis)
        assert g.tf == 0.0  # Table 3 has no rate filter: the controller is the static [kp, kd]
        return control.series(plant, control.ss([], [], [], [[g.kp, g.kd]], dt=DT))

    for axis, rows, inputs in (("yaw", [0, 1, 2, 3, 16, 17], (16, 17)), ("roll", [4, 5, 6, 7], (4, 5, 6, 7))):
        for i in inputs:
            own = np.ravel(axis_loop(axis, [i])(z))
            rest = np.ravel(axis_loop(axis, [r for r in rows if r != i])(z))
            got = np.ravel(channel_loop(stable_loops, list(act.ACTUATOR_INPUTS).index(i))(z))
            # Two constructions of the same transfer (rounding only: 1e-6 relative).
            np.testing.assert_allclose(got, own / (1 + rest), rtol=1e-6)
    # At Nyquist each rotor carries half the yaw loop, so its margin is 2 GM_yaw - 1 with
    # GM_yaw the yaw axis's own margin there (the per-axis picture, exactly).
    yaw_full = complex(np.ravel(axis_loop("yaw", [0, 1, 2, 3, 16, 17])(-1.0))[0]).real
    gm_yaw = -1.0 / yaw_full
    assert stable_loops.channel("front").gain_margin == pytest.approx(2 * gm_yaw - 1, rel=1e-6)


def test_vehicle_noise_equals_a_simulation_and_the_plot_draws(stable_loops, rng):
    import matplotlib

    matplotlib.use("Agg")
    noise = command_noise(stable_loops)
    sys = noise_transfer(stable_loops)
    sigma = np.array([0.0] * 3 + [noise.rate_sample_std_rad_s] * 3)
    n = 40000
    # Slowest closed-loop pole: yaw, 5,300 samples; 60,000 of burn-in leave 1e-10 of it.
    rms = simulated_commands_rms(stable_loops, sigma, n, rng, burn_in=60000)
    predicted = np.concatenate([noise.servo_rms_rad, noise.rotor_rms_rad_s])
    for out in (0, 1, 4, 8):
        se = rms_standard_error(sys, sigma, out, n, 30000)  # 30,000 lags: the slow pole's memory
        assert rms[out] == pytest.approx(predicted[out], rel=4 * se)  # 4 standard errors, as above
    json.dumps(noise.to_dict(), allow_nan=False)
    json.dumps(stable_loops.to_dict(), allow_nan=False)
    fig = plot_actuator_margins(stable_loops)
    assert len(fig.axes[0].patches) == len(ACTUATORS)
    assert input_loop(stable_loops).ninputs == 10


# --- left and right yaw servos ----------------------------------------------------------------


def _mirror(labels, odd):
    """Permutation-with-signs of the reflection y -> -y on named signals: FL <-> FR, RL <-> RR,
    and a sign change for the names in ``odd`` (roll and yaw angles and rates, lateral velocity)."""
    swap = {"FL": "FR", "FR": "FL", "RL": "RR", "RR": "RL"}
    labels = list(labels)
    s = np.zeros((len(labels), len(labels)))
    for i, name in enumerate(labels):
        leg = next((k for k in swap if k in name), None)
        s[labels.index(name.replace(leg, swap[leg]) if leg else name), i] = -1.0 if name in odd else 1.0
    return s


def test_left_and_right_yaw_servos_differ_only_by_the_rotors_spin(model, vehicle, model_copy):
    """The reflection y -> -y maps the vehicle onto itself with the rotors' spins swapped.

    So the left yaw servos' small gain margin is no sign error: the linear model, its
    input columns and the torque map are exact mirror images once the spins are swapped,
    and then the left and right servos exchange their margins. (The mechanism, with
    numbers, is in :mod:`lavctl.linear.actuators`.)
    """
    from lavctl import linearize, load_vehicle
    from lavctl.linear.model import REDUCED_NAMES

    swapped = linearize(load_vehicle(model_copy(
        ('spin = { value = 1, unit = "1", source = "assumed: front rotor turns counter-clockwise seen from above" }',
         'spin = { value = -1, unit = "1", source = "test: swapped" }'),
        ('spin = { value = -1, unit = "1", source = "assumed: counter-rotating to the front rotor (tandem)" }',
         'spin = { value = 1, unit = "1", source = "test: swapped" }'))))
    sx = _mirror(REDUCED_NAMES, {"qx", "qz", "p_rad_s", "r_rad_s", "v_m_s"})
    su = _mirror(model.sys.input_labels, set())
    sy = _mirror(model.sys.output_labels, {n for n in model.sys.output_labels if n.startswith(("roll", "yaw"))})
    a, b, c = (np.asarray(m) for m in (model.sys.A, model.sys.B, model.sys.C))
    a_s, b_s, c_s = (np.asarray(m) for m in (swapped.sys.A, swapped.sys.B, swapped.sys.C))
    scale = np.max(np.abs(a))
    # The same Jacobians of mirrored trims: equal to rounding (1e-12 of the largest entry).
    np.testing.assert_allclose(sx @ a @ sx.T, a_s, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(sx @ b @ su.T, b_s, rtol=0, atol=1e-12 * np.max(np.abs(b)))
    np.testing.assert_allclose(sy @ c @ sx.T, c_s, rtol=0, atol=1e-12)
    # The torque map too (torques mirror as pitch +, roll -, yaw -), while unswapped it is not.
    t_mirror = su @ model.torque_map @ np.diag([1.0, -1.0, -1.0])
    np.testing.assert_allclose(t_mirror, swapped.torque_map, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(t_mirror - model.torque_map)) > 1.0  # the servos' yaw column flips
    # Without the swap the model is not its own mirror image, but only where the spin enters:
    # nothing in the roll and pitch rate rows (the counter-rotating rotors' momenta cancel at
    # the trim, equal speeds, so there is no gyroscopic coupling to first order).
    odd = (a - sx @ a @ sx.T) / 2
    # (The odd part is there: the rotors' reaction torque in the yaw row, 0.16 (rad/s^2)/A, and
    # their speeds' response to the servos, 3.4 (rad/s^2)/A; in those two rows rounding, 1e-17.)
    names = list(REDUCED_NAMES)
    assert np.max(np.abs(odd[[names.index("p_rad_s"), names.index("q_rad_s")]])) <= 1e-9 * np.max(np.abs(odd))
    assert np.max(np.abs(odd[names.index("r_rad_s")])) > 0.1

    gains = scaled_roll(vehicle.params.gains)
    ours, theirs = (actuator_loops(m, gains, disk=False) for m in (model, swapped))
    for left, right in (("FL", "FR"), ("RL", "RR")):
        ours_l, ours_r = (ours.channel(f"{s}_yaw") for s in (left, right))
        theirs_l, theirs_r = (theirs.channel(f"{s}_yaw") for s in (left, right))
        # Mirror-image loops: the same transfer function, so the same margins up to the
        # root finders' refinement (1e-9 relative).
        assert theirs_r.gain_margin == pytest.approx(ours_l.gain_margin, rel=1e-9)
        assert theirs_l.gain_margin == pytest.approx(ours_r.gain_margin, rel=1e-9)
        assert theirs_r.phase_margin_deg == pytest.approx(ours_l.phase_margin_deg, abs=1e-7)
        # And the asymmetry is real and large (2.1 against 12.7 dB at these gains).
        assert ours_r.gain_margin_db - ours_l.gain_margin_db > 6.0
