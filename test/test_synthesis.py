"""LMI synthesis: feasibility, agreement with the numpy verifier, diagnostics of infeasibility."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from microrobot_control.config import AXES, load_robot
from microrobot_control.control.certificates import summarize, verify_gains
from microrobot_control.control.design import synthesize
from microrobot_control.control.synthesis import SCALING, design_controller, design_observer
from microrobot_control.errors import SynthesisError
from microrobot_control.model import error_model, plant_model


def _failing(checks) -> list[str]:
    return [f"{c.axis} {c.name}: {c.value:.4g} ({c.note})" for c in checks if not c.ok]


def _observer_poles(a: float, L: np.ndarray) -> np.ndarray:
    A, _, C = plant_model(a)
    return np.linalg.eigvals(A - np.reshape(L, (2, 1)) @ C)


def _controller_poles(a: float, K: np.ndarray) -> np.ndarray:
    A, B, _ = error_model(a)
    return np.linalg.eigvals(A - B @ np.reshape(K, (1, 3)))


def _smallest_lambda(message: str) -> float:
    found = re.search(r"smallest feasible lambda is ([0-9.eE+-]+)", message)
    assert found, message
    return float(found.group(1))


# ---------------------------------------------------------------------------------------------
# The default design


def test_default_design_verifies(default_gains):
    checks = verify_gains(default_gains)
    assert _failing(checks) == []
    assert summarize(checks) == {"observer": True, "controller": True, "loop": True, "gaps": True}
    # Every axis is checked, observer, controller and sampled loop.
    assert {c.axis for c in checks} == set(AXES)


def test_default_design_keeps_the_imposed_lambda(default_design, settings, robot):
    gains, report = default_design
    np.testing.assert_array_equal(report.lambda_, settings.lambda_)
    np.testing.assert_array_equal([ax.lambda_ for ax in gains.axes], settings.lambda_)
    assert report.lambda_min is None
    assert gains.a == robot.a
    assert gains.b == robot.b
    assert gains.u_max == robot.u_max
    assert gains.formulation == "weighted"


def test_default_observer_poles_beat_the_decay_rate(default_gains, settings):
    for i, ax in enumerate(default_gains.axes):
        poles = _observer_poles(default_gains.a, ax.L)
        assert np.all(poles.real < -settings.mu[i] / 2.0), poles
        assert np.all(poles.real > -settings.observer_pole_limit[i]), poles


def test_default_controller_poles_within_alpha_and_limit(default_gains, settings):
    for i, ax in enumerate(default_gains.axes):
        poles = _controller_poles(default_gains.a, ax.K)
        assert np.all(poles.real < -settings.alpha[i]), poles
        assert np.all(poles.real > -settings.controller_pole_limit[i]), poles


def test_default_input_bound_budget(default_design, robot, scenario, settings):
    _, report = default_design
    expected = robot.accel_max - np.abs(scenario.gravity) - settings.feedforward_headroom
    np.testing.assert_allclose(report.u_bar_max, expected, rtol=1e-14)
    # LMI 52: the peak of |K X~| over the invariant ellipsoid stays within the budget.
    gains = default_design[0]
    for ax, bound in zip(gains.axes, report.u_bar_max, strict=True):
        assert ax.u_bar_max == bound
        assert float(ax.K @ ax.Xc @ ax.K) <= bound**2 * (1.0 + 1e-9)


def test_minimize_lambda(minimized_design, settings):
    gains, report = minimized_design
    assert report.lambda_min is not None
    assert np.all(report.lambda_min <= settings.lambda_)
    assert np.all(report.lambda_min > 0.0)
    np.testing.assert_array_equal([ax.lambda_ for ax in gains.axes], report.lambda_min)
    assert _failing(verify_gains(gains)) == []


def test_paper_formulation_feasible_and_verifies(paper_design, paper_settings, scenario):
    gains, report = paper_design
    assert gains.formulation == "paper"
    assert not gains.feed_gravity
    np.testing.assert_array_equal(report.lambda_, [0.9651, 0.9651, 1.325])  # Table 3
    for i, ax in enumerate(gains.axes):
        np.testing.assert_array_equal(ax.Cz, np.eye(3))
        np.testing.assert_array_equal(ax.X0, [scenario.position0[i], 0.0, 0.0])  # Table 2
        assert ax.mu == paper_settings.mu[i]
    assert _failing(verify_gains(gains)) == []


# ---------------------------------------------------------------------------------------------
# Infeasible designs


def test_infeasible_lambda_names_lmi38_and_a_feasible_lambda(
    robot, scenario, settings, minimized_design
):
    lam = settings.lambda_.copy()
    lam[0] = 1e-3
    with pytest.raises(SynthesisError, match="LMI 38") as excinfo:
        synthesize(robot, scenario, dataclasses.replace(settings, lambda_=lam))
    message = str(excinfo.value)
    assert "controller x" in message
    assert "lambda = 0.001" in message
    smallest = _smallest_lambda(message)
    # It is the attenuation --minimize-lambda finds on that axis ...
    np.testing.assert_allclose(smallest, minimized_design[1].lambda_min[0], rtol=1e-5)
    # ... and, as the message says, it can be used.
    lam[0] = smallest
    usable = dataclasses.replace(settings, lambda_=lam)
    gains, _ = synthesize(robot, scenario, usable)
    assert _failing(verify_gains(gains)) == []


def test_impossible_input_bound_names_lmis_51_52(robot, settings):
    kwargs = dict(
        Cz=settings.Cz[0],
        X0=settings.initial_error[0],
        u_bar_max=1e-3,
        alpha=float(settings.alpha[0]),
        pole_limit=float(settings.controller_pole_limit[0]),
        axis="x",
    )
    for lam in (float(settings.lambda_[0]), None):
        with pytest.raises(SynthesisError, match="LMIs 51-52") as excinfo:
            design_controller(robot.a, lambda_=lam, **kwargs)
        assert "controller x" in str(excinfo.value)
        assert "u_bar_max = 0.001" in str(excinfo.value)


def test_observer_pole_limit_below_decay_rate_is_rejected(robot):
    with pytest.raises(SynthesisError, match="LMI 25"):
        design_observer(robot.a, 1000.0, pole_limit=400.0)
    with pytest.raises(SynthesisError, match="mu must be positive"):
        design_observer(robot.a, 0.0)


def test_controller_pole_limit_below_alpha_is_rejected(robot, settings):
    with pytest.raises(SynthesisError, match="pole_limit"):
        design_controller(
            robot.a,
            Cz=settings.Cz[0],
            X0=settings.initial_error[0],
            u_bar_max=10.0,
            alpha=100.0,
            pole_limit=50.0,
        )


# ---------------------------------------------------------------------------------------------
# Another robot


def test_smaller_robot_synthesizes_and_verifies(
    config_variant: Callable[..., Path], robot, scenario, settings
):
    scale = 1.5e-4 / robot.radius
    path = config_variant(
        "robot.yaml", {"radius": 1.5e-4, "mass": robot.mass * scale**3}, name="small.yaml"
    )
    small = load_robot(path)
    np.testing.assert_allclose(small.density, robot.density, rtol=1e-12)
    np.testing.assert_allclose(small.b, robot.b, rtol=1e-12)
    np.testing.assert_allclose(small.a, robot.a / scale**2, rtol=1e-12)
    np.testing.assert_allclose(small.u_max, robot.u_max / scale**3, rtol=1e-12)
    gains, _ = synthesize(small, scenario, settings)
    assert gains.a == small.a
    assert gains.u_max == small.u_max
    assert _failing(verify_gains(gains)) == []
    for i, ax in enumerate(gains.axes):
        poles = _controller_poles(small.a, ax.K)
        assert np.all(poles.real < -settings.alpha[i]), poles


# ---------------------------------------------------------------------------------------------
# The mapping from the scaled LMIs back to SI


@pytest.mark.parametrize(("mu", "pole_limit"), [(2500.0, 10000.0), (1200.0, 4000.0), (2.0, None)])
def test_design_observer_si_mapping(robot, mu, pole_limit):
    a = robot.a
    obs = design_observer(a, mu, pole_limit=pole_limit)
    poles = _observer_poles(a, obs.L)
    assert np.all(poles.real < -mu / 2.0), poles
    if pole_limit is not None:
        assert np.all(poles.real > -pole_limit), poles

    # The same loop in the solver's units (mm, 10 ms): similar, with time scaled by t_s.
    S = SCALING.observer_state()
    Si = np.linalg.inv(S)
    A, _, C = plant_model(a)
    As = SCALING.t_s * S @ A @ Si
    Cs = C @ Si / SCALING.p_s
    Ls = SCALING.t_s * SCALING.p_s * S @ obs.L.reshape(2, 1)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(As - Ls @ Cs)),
        np.sort_complex(SCALING.t_s * poles),
        rtol=1e-9,
    )
    # Po maps back to the scaled variable, which the LMI kept >= I.
    Po_s = Si @ obs.Po @ Si
    assert np.linalg.eigvalsh((Po_s + Po_s.T) / 2.0).min() > 1.0 - 1e-6

    # LMI 25 holds in SI with the returned L and Po (equilibrated to decide the sign).
    Mo = obs.Po @ obs.L.reshape(2, 1)
    lmi = A.T @ obs.Po + obs.Po @ A - C.T @ Mo.T - Mo @ C + mu * obs.Po
    lmi = (lmi + lmi.T) / 2.0
    d = 1.0 / np.sqrt(np.abs(np.diag(lmi)))
    assert np.linalg.eigvalsh(d[:, None] * lmi * d[None, :]).max() < 0.0


def test_design_controller_si_mapping(robot, settings):
    a = robot.a
    ctl = design_controller(
        a,
        Cz=settings.Cz[0],
        X0=settings.initial_error[0],
        u_bar_max=15.0,
        lambda_=2.0,
        alpha=50.0,
        pole_limit=500.0,
    )
    poles = _controller_poles(a, ctl.K)
    assert np.all(poles.real < -50.0), poles
    assert np.all(poles.real > -500.0), poles
    # Xc > 0, X~(0) in its ellipsoid (LMI 51) and the gain within the bound on it (LMI 52), SI.
    assert np.linalg.eigvalsh((ctl.Xc + ctl.Xc.T) / 2.0).min() > 0.0
    x0 = settings.initial_error[0]
    assert float(x0 @ np.linalg.solve(ctl.Xc, x0)) <= 1.0 + 1e-6
    assert float(ctl.K @ ctl.Xc @ ctl.K) <= 15.0**2 * (1.0 + 1e-6)
    assert ctl.lambda_ == 2.0
    assert not ctl.minimized


# ---------------------------------------------------------------------------------------------
# Analysis of a given gain (certificates for gains made another way, e.g. an LQR)


def test_analysing_the_designs_own_gain_finds_at_most_its_lambda(default_gains):
    from microrobot_control.control.synthesis import analyse_controller

    ax = default_gains.axes[0]
    found = analyse_controller(
        default_gains.a, ax.K, Cz=ax.Cz, X0=ax.X0, u_bar_max=ax.u_bar_max, alpha=ax.alpha
    )
    np.testing.assert_array_equal(found.K, ax.K)
    # the design's Xc is one feasible point of this analysis, so the least lambda is no larger
    assert found.lambda_ <= ax.lambda_ * (1.0 + 1e-6)
    assert found.lambda_ > 0.5 * ax.lambda_


def test_analysis_refuses_a_decay_the_gain_does_not_have(default_gains):
    from microrobot_control.control.synthesis import analyse_controller

    ax = default_gains.axes[0]
    A, B, _ = error_model(default_gains.a)
    slowest = -np.linalg.eigvals(A - B @ ax.K.reshape(1, 3)).real.max()
    with pytest.raises(SynthesisError, match="for the given gain"):
        analyse_controller(
            default_gains.a,
            ax.K,
            Cz=ax.Cz,
            X0=ax.X0,
            u_bar_max=ax.u_bar_max,
            alpha=1.1 * slowest,
        )


def test_observer_analysis(default_gains):
    from microrobot_control.control.certificates import observer_checks
    from microrobot_control.control.synthesis import analyse_observer

    ax = default_gains.axes[0]
    # the design places its poles on -mu/2 exactly: certify a decay a hair slower
    mu = 0.99 * ax.mu
    Po = analyse_observer(default_gains.a, ax.L, mu=mu)
    checked = dataclasses.replace(ax, Po=Po, mu=mu)
    assert all(c.ok for c in observer_checks("x", checked, default_gains.a, 1e-3))
    A, _, C = plant_model(default_gains.a)
    slowest = -np.linalg.eigvals(A - ax.L.reshape(2, 1) @ C).real.max()
    for too_fast in (ax.mu, 2.2 * slowest):  # on the line, and beyond it
        with pytest.raises(SynthesisError, match="left of -mu/2"):
            analyse_observer(default_gains.a, ax.L, mu=too_fast)
