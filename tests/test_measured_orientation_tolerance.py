"""A measured orientation passed to ``runner.step(dt, y=...)`` is sensor data: it is normalized
(a quaternion) or projected onto the nearest rotation (a rotation matrix) when it is valid
within 1e-2, and refused beyond with a message naming ``y`` (README, "Orientation
conventions"), for every runner of a rotation space: goal-tangent and Ude, quaternions and
rotation matrices."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.errors import InvalidInputError
from dmpkit.manifold import ManifoldDMP
from dmpkit.spaces import (
    MEASURED_QUATERNION_TOLERANCE,
    MEASURED_ROTATION_TOLERANCE,
    SO3,
    UnitQuaternion,
    quat_exp,
    quat_multiply,
    quat_to_rotation,
)

DT = 0.01


def _demos():
    t = np.linspace(0.0, 1.0, 120)
    rv = np.outer(t, [0.3, 0.5, 0.2]) + 0.1 * np.stack([np.sin(3 * t), t**2, 0 * t], 1)
    q = quat_multiply(
        quat_exp(rv), np.array([0.9, 0.1, 0.3, -0.3]) / np.linalg.norm([0.9, 0.1, 0.3, -0.3])
    )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return t, q, quat_to_rotation(q).as_matrix()


_T, _Q, _R = _demos()
_DMPS = {
    "so3": dk.DMP(12, space=SO3()).fit((_T, _R)),
    "so3, ude": dk.DMP(12, "ude", space=SO3()).fit((_T, _R)),
    "quaternion, ude": dk.DMP(12, "ude", space=UnitQuaternion()).fit((_T, _Q)),
    "quaternion": dk.DMP(12, space=UnitQuaternion()).fit((_T, _Q)),
}
_SO3 = ("so3", "so3, ude")


def _pair(name):
    """Two runners one step in: the measurement is taken from the first's state."""
    a, b = _DMPS[name].runner(), _DMPS[name].runner()
    a.step(DT)
    b.step(DT)
    return a, b


def _assert_same(s, t):
    for u, v in zip(s[2:], t[2:], strict=True):
        np.testing.assert_allclose(u, v, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", list(_DMPS))
def test_measured_orientation_scaled_within_tolerance_is_normalized(name):
    """The new user's case: ``y = R (1 + 1e-5)`` (and 3e-3, a quaternion off by 1e-3 in norm)
    steps as ``y = R`` does (the polar factor of ``c R`` is ``R``; ``q / |q|``)."""
    for scale in (1.0 + 1e-5, 1.0 + 3e-3, 1.0 - 1e-3):
        a, b = _pair(name)
        y = a.state.y
        _assert_same(a.step(DT, y=y * scale), b.step(DT, y=y.copy()))


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-1.5e-3, 1.5e-3), min_size=6, max_size=6),
    st.sampled_from(_SO3),
)
def test_measured_rotation_with_symmetric_error_is_projected(p, name):
    """``R (I + P)`` with ``P`` symmetric and small (``max |R^T R - I| <= 1e-2``) has the
    polar factor ``R``: the step equals the step on ``R`` itself."""
    a, b = _pair(name)
    sym = np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])
    r = a.state.y
    y = r @ (np.eye(3) + sym)
    assert np.abs(y.T @ y - np.eye(3)).max() <= MEASURED_ROTATION_TOLERANCE
    _assert_same(a.step(DT, y=y), b.step(DT, y=r.copy()))


@pytest.mark.parametrize("name", list(_DMPS))
@pytest.mark.parametrize("scale", [1.05, 0.97])
def test_measured_orientation_beyond_tolerance_is_refused_by_name(name, scale):
    a, _ = _pair(name)
    with pytest.raises(InvalidInputError) as exc:
        a.step(DT, y=a.state.y * scale)
    msg = str(exc.value)
    assert msg.startswith("y") and "0.01" in msg
    assert "normalize=True" not in msg  # step() takes no such argument


@pytest.mark.parametrize("name", _SO3)
def test_measured_reflection_is_refused(name):
    a, _ = _pair(name)
    with pytest.raises(
        InvalidInputError, match=r"^y must be a rotation matrix .*det R > 0.*a reflection"
    ):
        a.step(DT, y=-a.state.y)


@pytest.mark.parametrize("name", _SO3)
def test_runner_normalize_does_not_change_the_measurement_rule(name):
    """``runner(normalize=True)`` projects start and goal only: the measured matrix within
    1e-2 is projected either way, beyond it refused either way."""
    r = _DMPS[name].runner(normalize=True)
    r.step(DT)
    r.step(DT, y=r.state.y * (1 + 1e-5))
    with pytest.raises(InvalidInputError):
        r.step(DT, y=r.state.y * 1.05)


def test_measured_quaternion_of_other_dtypes_and_lists_is_normalized():
    """A float32 array or a list takes the validating path: the same 1e-2 rule."""
    for name in ("quaternion", "quaternion, ude"):
        a, b = _pair(name)
        y = a.state.y * (1 + 1e-3)
        _assert_same(a.step(DT, y=y.astype(np.float32)), b.step(DT, y=y.astype(np.float32)))
        a, b = _pair(name)
        y = a.state.y
        _assert_same(a.step(DT, y=list(y * (1 + 1e-3))), b.step(DT, y=y.copy()))


def test_runner_docstring_states_the_measurement_rule():
    """The docstring said a measured point is validated "without projection"; it names the
    tolerances the code applies."""
    doc = ManifoldDMP.runner.__doc__
    assert "without projection)." not in doc.replace("\n", " ").split("measured")[-1]
    assert "MEASURED_QUATERNION_TOLERANCE" in doc and "MEASURED_ROTATION_TOLERANCE" in doc
    assert MEASURED_QUATERNION_TOLERANCE == MEASURED_ROTATION_TOLERANCE == 1e-2


def test_the_goal_setter_gives_advice_it_can_take():
    # it said "pass normalize=True", which the setter does not have
    import dmpkit as dk
    from dmpkit.spaces import nearest_rotation

    t = np.linspace(0.0, 1.0, 100)
    angles = 0.8 * t
    rotations = np.array(
        [
            [[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]]
            for a in angles
        ]
    )
    run = dk.DMP(10, space=dk.SO3()).fit((t, rotations)).runner()
    bad = rotations[-1] * 1.001
    with pytest.raises(dk.InvalidInputError, match="goal setter does not project") as info:
        run.goal = bad
    assert "normalize=True" not in str(info.value)
    run.goal = nearest_rotation(bad)  # what the message says to do works
    np.testing.assert_allclose(run.goal, rotations[-1], atol=1e-9)
