"""The fit's servo model (identification.servo_model): exact sensitivities, continuity through stick
events, the clock offset, the compiled model against the virtual machine.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lavctl import LavctlError, identify, synthesize_experiment
from lavctl.identification import (
    DEFAULT_FREE,
    ServoFitProblem,
    parse_free,
)

from .conftest import central_jacobian
from .identification_cases import rich_set, started_off, true_value


def test_parse_free_accepts_symbols_and_field_names():
    assert parse_free(["Kt", "ksp", "A2"]) == ("kt", "ksp", "a2")
    with pytest.raises(LavctlError, match="unknown servo parameter 'Kx'.*did you mean 'Kt'"):
        parse_free(["Kx"])
    with pytest.raises(LavctlError, match="listed twice"):
        parse_free(["Kt", "kt"])


def test_sensitivities_match_central_differences(vehicle):
    """The forward sensitivities through stick-slip are the derivative of the sampled angle.

    Central differences with a step of 1e-6 in log-parameter have truncation
    error ~1e-12 relative; a stick event crossed within the step would show as
    a kink, which a piecewise smooth model has only on a set of measure zero.
    The check is 1e-5 of each column's largest entry.
    """
    rng = np.random.default_rng(3)
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=3.0, rng=rng)
    problem = ServoFitProblem(vehicle, "roll", [exp], initial=started_off(vehicle, "roll"))
    assert problem.columns == DEFAULT_FREE and problem.tie_ke  # J among them, Ke following Kt
    z = problem.z0 + np.r_[0.01 * rng.standard_normal(len(DEFAULT_FREE)), 0.0]
    exact = problem.jacobian(z)
    fd = central_jacobian(problem.residual, z, [1e-6] * z.size)
    scale = np.max(np.abs(fd), axis=0)
    assert np.all(scale > 0)
    assert np.max(np.abs(exact - fd) / scale) < 1e-5


def test_the_fit_is_continuous_through_stick_events(vehicle):
    """Well posed with true stick: scanning a2 (which moves every stop and break-away)
    over +-3 %, the frames' angles change continuously and as the exact Jacobian says.

    Over each of 30 steps of 0.2 % the change of every frame's angle matches
    the average of the Jacobians at the two ends to within 2 % of the largest
    change (it is 0.12 % here: second-order terms); a mode switch that
    jumped, or a stop the sensitivities did not see, would break it.
    """
    rng = np.random.default_rng(8)
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=3.0, rng=rng)
    problem = ServoFitProblem(vehicle, "roll", [exp])
    k = DEFAULT_FREE.index("a2")
    zs = [problem.z0 + np.eye(problem.z0.size)[k] * x for x in np.linspace(-0.03, 0.03, 31)]
    sims = [problem.residual(z).copy() for z in zs]
    jacs = [problem.jacobian(z)[:, k].copy() for z in zs]
    step = zs[1][k] - zs[0][k]
    changes = [b - a for a, b in zip(sims, sims[1:])]
    predicted = [0.5 * (ja + jb) * step for ja, jb in zip(jacs, jacs[1:])]
    largest = max(np.max(np.abs(c)) for c in changes)
    assert largest > 1e-4  # a2 matters to these frames
    assert max(np.max(np.abs(c - p)) for c, p in zip(changes, predicted)) < 0.02 * largest


def test_clock_offset_between_video_and_log_is_fitted(vehicle):
    """The frames show the leg 12 ms after their stamps (video and log synchronised by hand).

    Ignored, the offset wrecks the fit (Kt +70 %, Ksd +200 % here) and the
    residuals say so. Fitted (fit_delay), it comes out within 3 of its standard
    errors (under 0.3 ms) and every parameter within 3.5 of its own; Ksd's SE
    grows from 1 % to 4 %, since a delay and the rate feedforward both shift
    the phase.
    """
    experiments = rich_set(vehicle, "roll", 21, duration=10.0, clock_offset=0.012)
    ignored = identify(vehicle, "roll", experiments)
    worst = max(abs(math.log(p.value_si / true_value(vehicle, "roll", p.name))) / p.rel_se for p in ignored.parameters)
    assert worst > 5.0  # biased by many standard errors
    assert any("are correlated (Ljung-Box" in w for w in ignored.warnings)
    fitted = identify(vehicle, "roll", experiments, fit_delay=True)
    for exp in fitted.experiments:
        assert exp.delay_s == pytest.approx(0.012, abs=3 * exp.delay_se_s) and exp.delay_se_s < 1e-3
    for p in fitted.parameters:
        assert abs(math.log(p.value_si / true_value(vehicle, "roll", p.name))) < 3.5 * p.rel_se, p.symbol
    assert fitted.identifiable
    assert [w for w in fitted.warnings if not w.startswith("J is determined through the roll joint's gravity")] == []


def test_delay_column_is_the_derivative(vehicle):
    """The clock-offset column of the Jacobian against central differences (1e-5 of its scale)."""
    exp = synthesize_experiment(vehicle, "roll", "steps", duration=3.0, rng=np.random.default_rng(6),
                                clock_offset=-0.01)
    problem = ServoFitProblem(vehicle, "roll", [exp], fit_delay=True)
    z = problem.z0.copy()
    z[-1] = -0.008
    col = problem.jacobian(z)[:, -1]
    fd = central_jacobian(problem.residual, z, [1e-8] * z.size)[:, -1]
    assert np.max(np.abs(col - fd)) < 1e-5 * np.max(np.abs(fd))


def test_virtual_machine_and_compiled_model_agree(vehicle):
    """Without a C compiler the fit runs in CasADi's VM: the same residuals and Jacobian."""
    exp = synthesize_experiment(vehicle, "yaw", "steps", duration=1.5, rng=np.random.default_rng(2))
    compiled = ServoFitProblem(vehicle, "yaw", [exp])
    vm = ServoFitProblem(vehicle, "yaw", [exp], compiled=False)
    assert vm.backend.startswith("casadi-vm")
    z = compiled.z0 + 0.05
    assert vm.residual(z) == pytest.approx(compiled.residual(z), abs=1e-12)
    assert vm.jacobian(z) == pytest.approx(compiled.jacobian(z), rel=1e-9, abs=1e-12)
