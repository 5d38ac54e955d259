"""Propositions 2 and 3: Lyapunov identities, equality with Theorem 1, printed-law typos."""

import numpy as np
import pytest

from lie_regulator_ros import lie
from lie_regulator_ros.control import so3 as laws
from lie_regulator_ros.control.exosystem import harmonic_exosystem, paper_harmonics
from lie_regulator_ros.control.measurements import MeasurementModel, so3_body_measurements
from lie_regulator_ros.control.theorem1 import Gains, theorem1_law, theorem1_lyapunov

from .closed_loop_fd import central_difference, expm, random_rotation, skew

EXO = harmonic_exosystem(paper_harmonics(), 3)
GAINS = Gains(k_p=2.0, k_i=0.4, k_d=2.0)
J = np.diag([2.0, 1.5, 1.0])


def _meas(weights=(1.0, 0.7)):
    return MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                            weights=np.array(weights))


def _random_state(rng):
    return (random_rotation(rng), random_rotation(rng), rng.normal(size=3),
            rng.normal(size=EXO.state_dim), rng.normal(size=EXO.state_dim))


def _backstepping_fd(state, meas, coeffs):
    """Finite-difference dL_bs/dt and the predicted value at one closed-loop state."""
    R, Rd, om, w, d = state

    def evaluate(Rx, Rdx, omx, dx):
        y = so3_body_measurements(Rx, Rdx, meas.y_ring)
        return y, laws.backstepping_terms(Rx, omx, y, dx, J, GAINS, EXO, meas, *coeffs)

    _, out = evaluate(R, Rd, om, d)
    om_dot = np.linalg.solve(J, -np.cross(om, J @ om) + out.torque)

    def lyap(h):
        Rh = R @ expm(h * skew(om))
        Rdh = expm(h * skew(EXO.velocity(w))) @ Rd
        wh = w + h * (EXO.S @ w)
        dh = d + h * out.delta_dot
        y, o = evaluate(Rh, Rdh, om + h * om_dot, dh)
        return laws.backstepping_lyapunov(y, wh, dh, o.rate_error, J, GAINS, meas)

    return central_difference(lyap), float(
        laws.backstepping_lyapunov_rate(out.sigma, out.rate_error, GAINS))


def test_corrected_backstepping_lyapunov_identity():
    rng = np.random.default_rng(1)
    meas = _meas()
    for _ in range(40):
        fd, pred = _backstepping_fd(_random_state(rng), meas, laws.LAW_COEFFICIENTS['corrected'])
        assert pred <= 0.0
        assert fd == pytest.approx(pred, abs=1e-6, rel=1e-6)


def _near_equilibrium_states(rng, count=10, eps=1e-2):
    """
    R_e = I (sigma = 0), a large internal-model error w - delta and a small rate error.

    There L_bs' = -k_D |Omega~|^2 for the corrected law, while the printed beta leaves a
    term linear in Omega~ and w - delta, which is positive for one of +-Omega~.
    """
    meas = _meas()
    for _ in range(count):
        R = random_rotation(rng)
        w = rng.normal(size=EXO.state_dim)
        d = w + 2.0 * rng.normal(size=EXO.state_dim)
        omega_c = R.T @ EXO.velocity(d)
        v = eps * rng.normal(size=3)
        yield meas, [(R, R, omega_c + s * v, w, d) for s in (1.0, -1.0)]


def test_printed_backstepping_increases_lyapunov():
    rng = np.random.default_rng(2)
    increases = 0
    for meas, pair in _near_equilibrium_states(rng):
        printed = [_backstepping_fd(st, meas, laws.LAW_COEFFICIENTS['printed'])[0] for st in pair]
        corrected = [_backstepping_fd(st, meas, laws.LAW_COEFFICIENTS['corrected'])
                     for st in pair]
        increases += max(printed) > 1e-3  # far above the ~1e-7 finite-difference error
        for fd, pred in corrected:
            assert fd == pytest.approx(pred, abs=1e-6) and pred <= 0.0
    assert increases == 10


def test_printed_backstepping_mismatch_at_random_states():
    rng = np.random.default_rng(2)
    meas = _meas()
    mismatch = [abs(np.subtract(*_backstepping_fd(_random_state(rng), meas,
                                                  laws.LAW_COEFFICIENTS['printed'])))
                for _ in range(40)]
    assert max(mismatch) > 1.0


@pytest.mark.parametrize('typo', [(2.0, 0.5, 0.5), (1.0, 1.0, 0.5), (1.0, 0.5, 1.0)],
                         ids=['2sigma', 'kp_in_gamma', 'kp_in_beta'])
def test_each_printed_typo_alone_breaks_identity(typo):
    rng = np.random.default_rng(3)
    meas = _meas()
    worst = max(abs(np.subtract(*_backstepping_fd(_random_state(rng), meas, typo)))
                for _ in range(20))
    assert worst > 1e-2


def test_kinematic_lyapunov_identity():
    rng = np.random.default_rng(4)
    meas = _meas()
    for _ in range(40):
        R, Rd, _, w, d = _random_state(rng)
        y = so3_body_measurements(R, Rd, meas.y_ring)
        om_c, d_dot = laws.kinematic_law(R, y, d, GAINS, EXO, meas)

        def lyap(h):
            Rh = R @ expm(h * skew(om_c))
            Rdh = expm(h * skew(EXO.velocity(w))) @ Rd
            return theorem1_lyapunov(so3_body_measurements(Rh, Rdh, meas.y_ring),
                                     w + h * (EXO.S @ w), d + h * d_dot, GAINS, meas)

        pred = laws.kinematic_lyapunov_rate(laws.error_torque(y, meas), GAINS)
        assert central_difference(lyap) == pytest.approx(pred, abs=1e-7, rel=1e-6)


def test_proposition2_equals_theorem1_on_so3():
    rng = np.random.default_rng(5)
    meas = _meas((1.0, 0.3))
    R = np.stack([random_rotation(rng) for _ in range(50)])
    Rd = np.stack([random_rotation(rng) for _ in range(50)])
    d = rng.normal(size=(50, EXO.state_dim))
    y = so3_body_measurements(R, Rd, meas.y_ring)
    om_c, d_dot = laws.kinematic_law(R, y, d, GAINS, EXO, meas)
    u, d_dot_th = theorem1_law(lie.SO3, R, y, d, GAINS, EXO, meas)
    np.testing.assert_allclose(om_c, u, atol=1e-12, rtol=0)
    np.testing.assert_allclose(d_dot, d_dot_th, atol=1e-12, rtol=0)


def test_backstepping_batched_equals_single():
    rng = np.random.default_rng(6)
    meas = _meas()
    states = [_random_state(rng) for _ in range(5)]
    R, Rd, om, _, d = (np.stack(x) for x in zip(*states))
    y = so3_body_measurements(R, Rd, meas.y_ring)
    batch = laws.backstepping_law(R, om, y, d, J, GAINS, EXO, meas)
    for i in range(5):
        one = laws.backstepping_law(R[i], om[i], y[i], d[i], J, GAINS, EXO, meas)
        np.testing.assert_allclose(batch.torque[i], one.torque, atol=1e-13)
        np.testing.assert_allclose(batch.delta_dot[i], one.delta_dot, atol=1e-13)


def test_equilibrium_gives_zero_feedback():
    """At R_e = I with delta = w and Omega = R^T Omega_d the torque is the feedforward."""
    rng = np.random.default_rng(7)
    meas = _meas()
    R = random_rotation(rng)
    w = rng.normal(size=EXO.state_dim)
    om = R.T @ EXO.velocity(w)
    y = so3_body_measurements(R, R, meas.y_ring)
    out = laws.backstepping_law(R, om, y, w, J, GAINS, EXO, meas)
    np.testing.assert_allclose(out.sigma, 0.0, atol=1e-14)
    np.testing.assert_allclose(out.rate_error, 0.0, atol=1e-14)
    np.testing.assert_allclose(out.delta_dot, EXO.S @ w, atol=1e-13)
    # Then Omega' must equal d/dt(R^T Omega_d): J Omega' = -Omega x J Omega + Gamma.
    om_dot = np.linalg.solve(J, -np.cross(om, J @ om) + out.torque)
    expected = -np.cross(om, R.T @ EXO.velocity(w)) + R.T @ EXO.velocity(EXO.S @ w)
    np.testing.assert_allclose(om_dot, expected, atol=1e-12)


def test_unknown_law_is_rejected():
    meas = _meas()
    with pytest.raises(ValueError, match='law: must be one of'):
        laws.backstepping_law(np.eye(3), np.zeros(3), meas.y_ref, np.zeros(EXO.state_dim), J,
                              GAINS, EXO, meas, law='typo')
