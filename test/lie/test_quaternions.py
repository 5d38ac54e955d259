"""Quaternion conversions (lie.so3, on the kernels' scalars) against scipy's Rotation."""

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
from scipy.spatial.transform import Rotation

from lie_regulator_ros.lie import so3

QUATS = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(
    lambda q: np.linalg.norm(q) > 1e-3)


@settings(max_examples=300, deadline=None)
@given(q=QUATS, scale=st.floats(0.5, 2.0))
def test_conversions_match_scipy_and_invert_each_other(q, scale):
    R_ref = Rotation.from_quat(q).as_matrix()          # scipy: (x, y, z, w), normalised
    R = so3.quaternion_to_matrix(*(scale * np.asarray(q)))
    np.testing.assert_allclose(R, R_ref, atol=1e-12)
    back = so3.matrix_to_quaternion(R)
    assert back[3] >= 0.0 and abs(np.linalg.norm(back) - 1.0) < 1e-14
    want = np.asarray(q) / np.linalg.norm(q)
    want = want if want[3] >= 0.0 else -want
    if abs(want[3]) > 1e-9:                            # w = 0: both signs are w >= 0
        np.testing.assert_allclose(back, want, atol=1e-12)
    np.testing.assert_allclose(so3.quaternion_to_matrix(*back), R_ref, atol=1e-12)
