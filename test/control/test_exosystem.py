"""Exosystem builder and exact propagation, checked against closed-form harmonics."""

import numpy as np
import pytest
import scipy.integrate

from lie_regulator_ros.control.exosystem import (
    constant_velocity_model, Exosystem, Harmonic, harmonic_exosystem, paper_harmonics)


def test_paper_velocity_matches_closed_form():
    exo = harmonic_exosystem(paper_harmonics(), 3)
    assert exo.state_dim == 18
    t = np.linspace(0.0, 20.0, 41)
    v = exo.velocity(exo.state_at(t))
    expected = np.stack([np.cos(t), 2 * np.cos(5 * t), 3 * np.cos(7 * t)], axis=1)
    np.testing.assert_allclose(v, expected, atol=1e-12)


def test_phases_constant_and_repeated_frequencies():
    exo = harmonic_exosystem([Harmonic(2.0, [1.0, 0.5], [0.3, -1.0]),
                              Harmonic(2.0, [0.5, 0.0], 0.1)], 2, constant=[0.2, -0.4])
    assert exo.state_dim == 2 * 2 + 2      # equal frequencies merged
    t = np.array([0.0, 0.7, 3.1])
    v = exo.velocity(exo.state_at(t))
    expected = np.stack([np.cos(2 * t + 0.3) + 0.5 * np.cos(2 * t + 0.1) + 0.2,
                         0.5 * np.cos(2 * t - 1.0) - 0.4], axis=1)
    np.testing.assert_allclose(v, expected, atol=1e-12)


def test_transition_and_zoh_match_ode_solver():
    exo = harmonic_exosystem(paper_harmonics(), 3)
    rng = np.random.default_rng(0)
    w0, b = rng.normal(size=18), rng.normal(size=18)
    dt = 0.37
    sol = scipy.integrate.solve_ivp(lambda t, w: exo.S @ w + b, (0.0, dt), w0,
                                    rtol=1e-12, atol=1e-12, method='DOP853')
    np.testing.assert_allclose(exo.transition(dt) @ w0 + exo.zoh_input_matrix(dt) @ b,
                               sol.y[:, -1], atol=1e-10)


def test_skew_symmetry_is_enforced():
    with pytest.raises(ValueError, match='S: must be skew-symmetric'):
        Exosystem(S=np.array([[0.0, 1.0], [1.0, 0.0]]), C=np.eye(2), w0=np.zeros(2))


@pytest.mark.parametrize('kwargs, match', [
    (dict(harmonics=[Harmonic(-1.0, [1.0])], velocity_dim=1), 'frequency: must be'),
    (dict(harmonics=[Harmonic(1.0, [1.0, 2.0])], velocity_dim=1), 'amplitude: expected 1'),
    (dict(harmonics=[], velocity_dim=3), 'at least one harmonic'),
    (dict(harmonics=[Harmonic(float('nan'), [1.0])], velocity_dim=1), 'frequency'),
])
def test_bad_harmonics(kwargs, match):
    with pytest.raises(ValueError, match=match):
        harmonic_exosystem(**kwargs)


def test_constant_velocity_model_is_acc15():
    exo = constant_velocity_model(3)
    np.testing.assert_array_equal(exo.S, np.zeros((3, 3)))
    np.testing.assert_array_equal(exo.C, np.eye(3))
