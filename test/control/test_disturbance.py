"""
The disturbance estimate d_hat and the estimator attitude: Lyapunov decrease, kernel = numpy.

docs/derivations.md, "Constant disturbance torque": with J Omega' = -Omega x J Omega + Gamma
+ d, Gamma = Gamma_bs - d_hat and d_hat' = k_gamma Omega~, the function L_bs + |d -
d_hat|^2 / (2 k_gamma) has the rate -(k_p/2)|sigma|^2 - k_D |Omega~|^2 <= 0 along the closed
loop.  Checked by central differences along exact closed-loop curves, independently of the
law's own algebra (test/control/closed_loop_fd.py).
"""

import numpy as np
import pytest

from lie_regulator_ros.control import so3 as laws
from lie_regulator_ros.control.exosystem import harmonic_exosystem, paper_harmonics
from lie_regulator_ros.control.measurements import MeasurementModel, so3_body_measurements
from lie_regulator_ros.control.regulator import RegulatorConfig, SampledRegulator
from lie_regulator_ros.control.theorem1 import Gains

from .closed_loop_fd import central_difference, expm, random_rotation, skew

EXO = harmonic_exosystem(paper_harmonics(), 3)
GAINS = Gains(k_p=2.0, k_i=0.4, k_d=2.0)
J = np.array([[2.0, 0.1, 0.0], [0.1, 1.5, 0.2], [0.0, 0.2, 1.0]])
MEAS = MeasurementModel(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                        weights=np.array([1.0, 0.7]))
pytestmark = pytest.mark.jit_fallback


def _fd(rng, k_gamma, coeffs):
    R, Rd = random_rotation(rng), random_rotation(rng)
    om, w, d = rng.normal(size=3), rng.normal(size=EXO.state_dim), rng.normal(size=EXO.state_dim)
    dist, dhat = rng.normal(size=3), rng.normal(size=3)

    def law(Rx, Rdx, omx, dx, dhx):
        y = so3_body_measurements(Rx, Rdx, MEAS.y_ring)
        return y, laws.backstepping_terms(Rx, omx, y, dx, J, GAINS, EXO, MEAS, *coeffs,
                                          disturbance=dhx, k_gamma=k_gamma)

    _, out = law(R, Rd, om, d, dhat)
    om_dot = np.linalg.solve(J, -np.cross(om, J @ om) + out.torque + dist)

    def lyap(h):
        Rh = R @ expm(h * skew(om))
        Rdh = expm(h * skew(EXO.velocity(w))) @ Rd
        wh = w + h * (EXO.S @ w)
        dh = d + h * out.delta_dot
        dhh = dhat + h * out.disturbance_dot
        y, o = law(Rh, Rdh, om + h * om_dot, dh, dhh)
        return laws.backstepping_lyapunov(y, wh, dh, o.rate_error, J, GAINS, MEAS,
                                          disturbance_error=dist - dhh, k_gamma=k_gamma)

    return central_difference(lyap), float(
        laws.backstepping_lyapunov_rate(out.sigma, out.rate_error, GAINS))


@pytest.mark.parametrize('k_gamma', [0.3, 1.0, 5.0])
def test_disturbance_estimate_keeps_lyapunov_decrease(k_gamma):
    rng = np.random.default_rng(11)
    for _ in range(30):
        fd, pred = _fd(rng, k_gamma, laws.LAW_COEFFICIENTS['corrected'])
        assert pred <= 0.0
        assert fd == pytest.approx(pred, abs=1e-6, rel=1e-6)


def test_without_the_estimate_a_disturbance_breaks_the_decrease():
    # d_hat frozen at 0 (k_gamma -> the term |d|^2/2k_gamma is constant): the rate gains
    # Omega~^T d, of either sign; the identity fails at most states.
    rng = np.random.default_rng(12)
    misses = 0
    for _ in range(20):
        R, Rd = random_rotation(rng), random_rotation(rng)
        om, w, d = rng.normal(size=3), rng.normal(size=EXO.state_dim), \
            rng.normal(size=EXO.state_dim)
        dist = rng.normal(size=3)
        y = so3_body_measurements(R, Rd, MEAS.y_ring)
        out = laws.backstepping_law(R, om, y, d, J, GAINS, EXO, MEAS)
        om_dot = np.linalg.solve(J, -np.cross(om, J @ om) + out.torque + dist)

        def lyap(h, R=R, Rd=Rd, om=om, w=w, d=d, out=out, om_dot=om_dot):
            Rh = R @ expm(h * skew(om))
            Rdh = expm(h * skew(EXO.velocity(w))) @ Rd
            yh = so3_body_measurements(Rh, Rdh, MEAS.y_ring)
            dh = d + h * out.delta_dot
            o = laws.backstepping_law(Rh, om + h * om_dot, yh, dh, J, GAINS, EXO, MEAS)
            return laws.backstepping_lyapunov(yh, w + h * (EXO.S @ w), dh, o.rate_error, J,
                                              GAINS, MEAS)
        pred = laws.backstepping_lyapunov_rate(out.sigma, out.rate_error, GAINS)
        extra = float(out.rate_error @ dist)
        fd = central_difference(lyap)
        assert fd == pytest.approx(pred + extra, abs=1e-6, rel=1e-6)
        misses += abs(extra) > 1e-3
    assert misses >= 15


def _config(**kw):
    return RegulatorConfig(mode='backstepping', gains=GAINS, internal_model=EXO,
                           measurements=MEAS, inertia=J, disturbance_estimate=True,
                           k_gamma=kw.pop('k_gamma', 2.0), **kw)


@pytest.mark.parametrize('kw', [
    {}, {'disturbance_limit': [0.05, 0.5, np.inf]}, {'command_limit': [0.4, 0.4, 0.4]},
    {'estimator_gain': 0.3}, {'estimator_gain': 0.02, 'disturbance_limit': [0.1, 0.1, 0.1]}])
def test_kernel_matches_reference_with_disturbance_and_estimator(kw):
    rng = np.random.default_rng(3)
    cfg = _config(**kw)
    fast, ref = SampledRegulator(cfg), SampledRegulator(cfg, fast=False)
    assert ref.backend == 'numpy' and fast.backend != 'numpy'
    sf = sr = fast.initial_state(delta=rng.normal(size=EXO.state_dim))
    saturated = clamped = 0
    for k in range(40):
        y = np.stack([random_rotation(rng)[:, 0] for _ in range(2)])
        rate = rng.normal(size=3)
        att = random_rotation(rng) if k % 4 else None
        uf, sf, inf = fast.step(sf, y, rate, 0.01, attitude=att)
        ur, sr, inr = ref.step(sr, y, rate, 0.01, attitude=att)
        np.testing.assert_allclose(uf, ur, atol=1e-12, rtol=1e-12)
        np.testing.assert_allclose(sf.disturbance, sr.disturbance, atol=1e-12, rtol=1e-12)
        np.testing.assert_allclose(sf.delta, sr.delta, atol=1e-12, rtol=1e-12)
        np.testing.assert_allclose(sf.attitude, sr.attitude, atol=1e-12)
        assert inf.saturated == inr.saturated
        saturated += inf.saturated
        lim = cfg.disturbance_limit
        if lim is not None:
            assert np.all(np.abs(sf.disturbance) <= lim)
            clamped += bool(np.any(np.isclose(np.abs(sf.disturbance), lim)))
    if cfg.command_limit is not None:
        # always saturated here: anti-windup keeps d_hat at zero
        assert saturated == 40
        np.testing.assert_array_equal(sf.disturbance, np.zeros(3))
    else:
        assert np.any(sf.disturbance != 0.0)
    if cfg.disturbance_limit is not None:
        assert clamped > 0


def test_disturbance_estimate_update_is_dt_k_gamma_rate_error_and_anti_windup():
    cfg = _config(k_gamma=3.0, command_limit=[1e-3, 1e-3, 1e-3])
    reg = SampledRegulator(cfg)
    free = SampledRegulator(_config(k_gamma=3.0))
    y = np.array([[1.0, 0.0, 0.0], [0.0, 0.8, 0.6]])
    rate = np.array([0.3, -0.2, 0.1])
    s0 = free.initial_state()
    _, s1, info = free.step(s0, y, rate, 0.01)
    np.testing.assert_allclose(s1.disturbance, 0.01 * 3.0 * info.rate_error, rtol=1e-14)
    # saturated with anti-windup: d_hat not innovated
    _, s2, info2 = reg.step(s0, y, rate, 0.01)
    assert info2.saturated
    np.testing.assert_array_equal(s2.disturbance, np.zeros(3))
    # a hold keeps it
    _, s3, _ = free.hold(s1, rate, 0.01)
    np.testing.assert_array_equal(s3.disturbance, s1.disturbance)


def test_estimator_gain_one_uses_the_estimate_and_first_step_initialises_from_it():
    rng = np.random.default_rng(5)
    for gain in (1.0, 0.1):
        reg = SampledRegulator(_config(estimator_gain=gain))
        state = reg.initial_state()
        y = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        Rm = random_rotation(rng)
        _, s1, _ = reg.step(state, y, np.zeros(3), 0.01, attitude=Rm)
        np.testing.assert_array_equal(s1.attitude, Rm)          # first step: the estimate
        Rm2 = random_rotation(rng)
        _, s2, _ = reg.step(s1, y, np.zeros(3), 0.01, attitude=Rm2)
        if gain == 1.0:
            np.testing.assert_array_equal(s2.attitude, Rm2)
        else:
            # 10 % of the way from Rm (zero rate: propagation keeps Rm) to Rm2
            from scipy.spatial.transform import Rotation
            rel = Rotation.from_matrix(Rm.T @ Rm2).as_rotvec()
            want = Rm @ Rotation.from_rotvec(0.1 * rel).as_matrix()
            np.testing.assert_allclose(s2.attitude, want, atol=1e-12)


@pytest.mark.parametrize('bad, match', [
    ({'k_gamma': 0.0}, 'k_gamma'), ({'disturbance_limit': [0.1, -1.0, 0.1]},
                                    'disturbance_limit'),
    ({'estimator_gain': 1.5}, 'estimator_gain'), ({'estimator_gain': 0.0}, 'estimator_gain')])
def test_bad_disturbance_and_estimator_settings_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        _config(**bad)


def test_disturbance_estimate_needs_backstepping():
    with pytest.raises(ValueError, match='disturbance_estimate'):
        RegulatorConfig(mode='kinematic', gains=GAINS, internal_model=EXO, measurements=MEAS,
                        disturbance_estimate=True, k_gamma=1.0)
