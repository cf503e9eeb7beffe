"""The sensor chain (lavctl.sensing): the IMU's errors, the low-pass, Mahony's estimator and the legs' readings.

Each law is checked against an independent reimplementation in NumPy of what the module docstring
says, on the flight's own logged states: a definition the flight does not follow fails here.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy import signal

from lavctl import TABLE4, ClosedLoop
from lavctl.cli import main
from lavctl.controllers.estimator import mahony_update
from lavctl.dynamics.plant import N_STATES, OMEGA_B, PSI, QUAT, THETA, V_B
from lavctl.dynamics.spatial import euler_zyx_to_quat, quat_to_euler_zyx, quat_to_rotation
from lavctl.errors import ModelFileError
from lavctl.sensing import N_NOISE, SensorChain

from .conftest import write_on_prototype

DENSITY_DEG = 0.005  # the MPU-6000's rate noise density, deg/s/sqrt(Hz)
IMU_ZERO = {"gyro_noise_density": (0.0, "deg/s/sqrt(Hz)"), "gyro_bias": (0.0, "deg/s"),
            "gyro_bias_walk": (0.0, "deg/s/sqrt(s)"), "gyro_scale_error": (0.0, "1"),
            "accel_noise_density": (0.0, "ug/sqrt(Hz)"), "accel_bias": (0.0, "m/s^2"),
            "vibration_1x": (0.0, "deg/s"), "vibration_2x": (0.0, "deg/s")}


def _imu(**values):
    out = dict(IMU_ZERO)
    out.update(values)
    return out


def _model(path, **sections):
    return write_on_prototype(path, sections)


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """The MPU-6000's gyro noise through its 98 Hz low-pass, with the estimator and the legs' readings."""
    return _model(tmp_path_factory.mktemp("sensing") / "noisy.toml", sensors={"gyro_lowpass_hz": (98, "Hz")},
                  imu=_imu(gyro_noise_density=(DENSITY_DEG, "deg/s/sqrt(Hz)"), gyro_bias=(0.1, "deg/s"),
                           accel_noise_density=(400, "ug/sqrt(Hz)")),
                  estimator={"kp": (0.2, "1/s"), "ki": (0.0, "1/s^2")},
                  leg_sensors={"noise": (0.1, "deg"), "quantization": (0.26, "deg")})


@pytest.fixture(scope="module")
def noisy_loop(noisy):
    return ClosedLoop(noisy)


def test_one_seed_one_flight_byte_for_byte_and_two_seeds_two(noisy_loop, tmp_path):
    paths = []
    for k, seed in enumerate((7, 7, 8)):
        r = noisy_loop.fly(np.radians(TABLE4[2]), 1.5, seed=seed)
        paths.append(r.to_csv(tmp_path / f"flight{k}.csv"))
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b
    assert a != c


def test_a_hover_flights_gyro_noise_has_the_configured_density(noisy_loop):
    """Welch's one-sided density of the gyro's reading less the true rates through the same filter, in the
    band 2-40 Hz (above the bias, below the low-pass's knee; the filter's own gain divided out): the
    configured 0.005 deg/s/sqrt(Hz) within 10 %, on each axis."""
    r = noisy_loop.fly(np.zeros(3), 10.0, seed=3)
    beta = noisy_loop.gyro_pole
    omega = r.states[:, OMEGA_B]
    filtered = np.empty_like(omega)  # g[k] = beta g[k-1] + (1 - beta) omega[k-1], g[0] = omega[0] (+ bias)
    filtered[0] = omega[0]
    for k in range(1, omega.shape[0]):
        filtered[k] = beta * filtered[k - 1] + (1 - beta) * omega[k - 1]
    error = np.degrees(r.gyro - filtered)
    fs = 1.0 / r.dt
    f, pxx = signal.welch(error, fs=fs, nperseg=2048, axis=0, detrend="constant")
    z = np.exp(1j * 2 * np.pi * f / fs)
    gain2 = np.abs((1 - beta) / (z - beta)) ** 2
    band = (f > 2) & (f < 40)
    density = np.sqrt(np.mean(pxx[band] / gain2[band, None], axis=0))
    assert density == pytest.approx(np.full(3, DENSITY_DEG), rel=0.10)


def test_the_gyro_reads_scale_bias_noise_and_the_rotors_shake(tmp_path):
    """Without the low-pass the reading is (1 + s) omega + b + sigma n + A1 sum sin(phi) + A2 sum sin(2 phi),
    the draws and the phases from default_rng(seed) in the documented order (9 normals, then 2 uniform
    phases; then each sample's 17 normals), phi advanced by the rotors' speed each period."""
    vehicle = _model(tmp_path / "shake.toml", imu=_imu(
        gyro_noise_density=(0.01, "deg/s/sqrt(Hz)"), gyro_bias=(0.5, "deg/s"), gyro_scale_error=(0.02, "1"),
        vibration_1x=(0.1, "deg/s"), vibration_2x=(0.05, "deg/s"), gyro_bias_walk=(0.01, "deg/s/sqrt(s)")))
    loop = ClosedLoop(vehicle, compile=False)
    r = loop.fly(np.radians(TABLE4[1]), 0.3, seed=11)
    imu, dt = vehicle.params.imu, r.dt
    rng = np.random.default_rng(11)
    draws = rng.standard_normal(9)
    bias, scale = imu.gyro_bias * draws[0:3], imu.gyro_scale_error * draws[3:6]
    phases = rng.uniform(0.0, 2 * math.pi, 2)
    n = r.t.size
    noise = rng.standard_normal((1000, N_NOISE))[:n]  # one chunk's draws (a flight draws whole chunks)
    sample_std = math.sqrt(1 / (2 * dt))
    worst = 0.0
    for k in range(n):
        shake = sum(imu.vibration_1x * math.sin(p) + imu.vibration_2x * math.sin(2 * p) for p in phases)
        expected = (1 + scale) * r.states[k, OMEGA_B] + bias + imu.gyro_noise_density * sample_std * noise[k, 0:3] \
            + shake
        worst = max(worst, float(np.max(np.abs(r.gyro[k] - expected))))
        bias = bias + imu.gyro_bias_walk * math.sqrt(dt) * noise[k, 3:6]
        phases = np.fmod(phases + r.states[k, PSI] * dt, 2 * math.pi)
    assert worst < 1e-12  # rad/s


def test_the_estimator_without_correction_integrates_the_gyro(tmp_path):
    """kp = ki = 0: the estimate of sample k is forward Euler on the quaternion of the true rates of the
    samples before, normalised, from the true initial attitude (no IMU section: the gyro reads the truth)."""
    vehicle = _model(tmp_path / "dead.toml", estimator={"kp": (0.0, "1/s"), "ki": (0.0, "1/s^2")})
    r = ClosedLoop(vehicle, compile=False).fly(np.radians(TABLE4[2]), 0.5)
    q = r.states[0, QUAT].copy()
    worst = 0.0
    for k in range(r.t.size):
        euler = np.asarray(quat_to_euler_zyx(ca.DM(q)), dtype=float).ravel()  # roll, pitch, yaw
        worst = max(worst, float(np.max(np.abs(np.array([euler[1], euler[0], euler[2]]) - r.attitude_estimate[k]))))
        w, x, y, z = q
        p, qq, rr = r.states[k, OMEGA_B]
        q = q + r.dt * 0.5 * np.array([-x * p - y * qq - z * rr, w * p + y * rr - z * qq, w * qq + z * p - x * rr,
                                       w * rr + x * qq - y * p])
        q = q / np.linalg.norm(q)
    assert worst < 1e-12
    # The controller flew the estimate: the true attitude differs from it by the integration's lag.
    assert 1e-5 < float(np.max(np.abs(r.attitude - r.attitude_estimate))) < math.radians(0.1)


def test_mahony_pulls_the_estimate_to_the_accelerometers_tilt_with_time_constant_one_over_kp():
    """At rest, tilted (roll 0.1, pitch 0.05 rad) and estimated level: after 1/kp the tilt error falls to
    about 1/e of its start (first order in the small error), and the estimate holds no yaw."""
    truth = euler_zyx_to_quat(0.1, 0.05, 0.0)
    rotation = np.asarray(ca.DM(quat_to_rotation(truth)), dtype=float)
    accel = ca.DM(rotation.T @ np.array([0.0, 0.0, 9.81]))
    q, integral = ca.DM([1, 0, 0, 0]), ca.DM.zeros(3)
    kp, dt = 2.0, 1e-3
    for _ in range(int(round(1 / kp / dt))):
        q, integral = mahony_update(q, integral, ca.DM.zeros(3), accel, kp, 0.0, dt)
    roll, pitch, yaw = np.asarray(quat_to_euler_zyx(q), dtype=float).ravel()
    assert (0.1 - roll) / 0.1 == pytest.approx(math.exp(-1), rel=0.02)
    assert (0.05 - pitch) / 0.05 == pytest.approx(math.exp(-1), rel=0.02)
    assert abs(yaw) < 1e-3


def test_the_chain_reads_the_specific_force_and_rounds_the_legs(tmp_path):
    """SensorChain.read on a state of our own: the accelerometer's filter takes R^T (dv/dt + g e_z) + b_a +
    sigma n, the legs read round((theta + sigma n) / q) q."""
    vehicle = _model(tmp_path / "chain.toml", sensors={"gyro_lowpass_hz": (98, "Hz")},
                     imu=_imu(accel_noise_density=(400, "ug/sqrt(Hz)"), accel_bias=(0.05, "m/s^2")),
                     estimator={"kp": (0.5, "1/s"), "ki": (0.0, "1/s^2")},
                     leg_sensors={"noise": (0.1, "deg"), "quantization": (0.26, "deg")})
    chain = SensorChain(vehicle.params, 1e-3)
    x, state, noise = ca.SX.sym("x", N_STATES), ca.SX.sym("s", chain.n_state), ca.SX.sym("n", N_NOISE)
    x_read, state_next, _, _ = chain.read(x, state, noise)
    fun = ca.Function("read", [x, state, noise], [x_read, state_next])
    rng = np.random.default_rng(5)
    xv = np.zeros(N_STATES)
    xv[QUAT] = np.asarray(euler_zyx_to_quat(0.2, -0.1, 0.3), dtype=float).ravel()
    xv[V_B], xv[THETA] = [0.3, -0.2, 0.1], rng.uniform(-0.5, 0.5, 8)
    sv = chain.initial(xv, rng)
    sv[-10:-7] = [0.1, 0.2, -0.1]  # the world velocity a period before
    nv = rng.standard_normal(N_NOISE)
    read, nxt = (np.asarray(v, dtype=float).ravel() for v in fun(xv, sv, nv))
    rotation = np.asarray(ca.DM(quat_to_rotation(ca.DM(xv[QUAT]))), dtype=float)
    imu, legs, beta = vehicle.params.imu, vehicle.params.leg_sensors, chain.gyro_pole
    force = rotation.T @ ((rotation @ xv[V_B] - sv[-10:-7]) / 1e-3 + [0, 0, vehicle.params.environment.gravity])
    measured = force + sv[6 + 6:6 + 9] + imu.accel_noise_density * math.sqrt(500) * nv[6:9]
    assert nxt[3:6] == pytest.approx(beta * sv[3:6] + (1 - beta) * measured, abs=1e-12)
    step = legs.quantization
    assert read[THETA] == pytest.approx(step * np.floor((xv[THETA] + legs.noise * nv[9:17]) / step + 0.5), abs=1e-15)


def test_bad_sensor_values_and_seeds_are_refused(tmp_path, noisy_loop, capsys):
    with pytest.raises(ModelFileError, match=r"imu\.gyro_bias\.value.*must not be negative"):
        _model(tmp_path / "bad.toml", imu=_imu(gyro_bias=(-0.1, "deg/s")))
    with pytest.raises(ModelFileError, match=r"imu\.gyro_noise_density\.unit.*rate noise density"):
        _model(tmp_path / "bad2.toml", imu=_imu(gyro_noise_density=(0.005, "deg/s")))
    with pytest.raises(ValueError, match="seed must be a whole number"):
        noisy_loop.fly(np.zeros(3), 0.01, seed=-1)
    with pytest.raises(SystemExit) as stop:  # argparse's refusal: usage, then the one line that says why
        main(["simulate", "--pattern", "1", "--seed", "-1"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith("--seed: must be a whole number, 0 or more, "
                                                                     "got '-1'")


def test_the_hardware_models_yaw_estimate_drifts_by_its_gyro_bias():
    """The hardware model (docs/model-file.md): with no magnetometer the yaw estimate follows the gyro, so
    after 30 s of each settling Table 4 flight (5 and 6 leave the envelope) the true yaw is 1.9-2.1 deg
    from it: about 30 s of the seed-0 z bias's draw (0.1 deg/s std) and its walk."""
    import lavctl

    vehicle = lavctl.load_vehicle("prototype-hardware")
    loop = ClosedLoop(vehicle)
    drift = [float(np.degrees(abs(r.attitude[-1, 2] - r.attitude_estimate[-1, 2])))
             for r in (loop.fly(np.radians(TABLE4[k]), 30.0) for k in (1, 2, 3, 4, 7, 8))]
    assert max(drift) == pytest.approx(2.1, abs=0.05)
    assert min(drift) > 1.8


def test_the_imus_noise_wakes_table3s_unstable_roll_on_the_hardware_model(tmp_path):
    """Pattern 1 (pitch only) on the hardware model: without the [imu] section nothing moves the roll axis
    (the vehicle is symmetric), and Table 3's roll, unstable in the linear loop, sleeps; with it, the noise
    wakes it and the roll servos sit at their supply most of the last 5 s, their references swinging tens
    of degrees (docs/model-file.md: 97 %, 41 deg std)."""
    import lavctl
    from lavctl.model_files import builtin_dir

    text = (builtin_dir() / "prototype-hardware.toml").read_text(encoding="utf-8")
    quiet = tmp_path / "quiet.toml"
    quiet.write_text(text.split("\n[imu]\n")[0] + "\n", encoding="utf-8")  # [imu] and after cut
    for path, noisy in ((quiet, False), (None, True)):
        vehicle = lavctl.load_vehicle(path or "prototype-hardware")
        assert (vehicle.params.imu is not None) == noisy
        r = ClosedLoop(vehicle).fly(np.radians(TABLE4[1]), 10.0)
        tail = slice(-5000, None)
        at_supply = np.mean(np.abs(r.servo_voltage[tail, 4:]) >= 0.999 * vehicle.params.servo.roll.supply_voltage)
        swing = float(np.degrees(np.mean(np.std(r.theta_ref[tail, 4:], axis=0))))
        if noisy:
            assert at_supply > 0.9 and swing > 30
        else:
            assert at_supply == 0 and swing < 1e-6


def test_a_batch_flies_each_seed_as_fly_does(noisy_loop):
    """fly_batch with seeds flies, bit for bit, what fly flies with each (the chunk's noise drawn per flight)."""
    ref = np.radians(TABLE4[2])
    batch = noisy_loop.fly_batch([ref, ref], 1.2, seeds=[7, 8])
    for seed, r in zip((7, 8), batch):
        alone = noisy_loop.fly(ref, 1.2, seed=seed)
        assert np.array_equal(r.states, alone.states) and np.array_equal(r.gyro, alone.gyro)
    assert not np.array_equal(batch[0].states, batch[1].states)
    with pytest.raises(ValueError, match="one seed per flight"):
        noisy_loop.fly_batch([ref, ref], 0.1, seeds=[1])
