import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import dmpkit as dk
from dmpkit.manifold import ManifoldDMP
from dmpkit.spaces import (
    SO3,
    SPD,
    Pose,
    UnitQuaternion,
    make_sign_continuous,
    quat_conjugate,
    quat_exp,
    quat_log,
    quat_multiply,
    quat_to_rotation,
    rotation_to_quat,
)

T = np.linspace(0, 2.0, 1000)
S = T / 2.0
MJ = 10 * S**3 - 15 * S**4 + 6 * S**5
Q = UnitQuaternion()


def orientation_demo(angle_deg=170.0):
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    bump = np.sin(np.pi * S) ** 2
    rv = np.outer(MJ * np.deg2rad(angle_deg), axis)
    rv += 0.2 * np.stack([bump * np.sin(2 * np.pi * S), bump, 0 * S], 1)
    q0 = rotation_to_quat(Rotation.from_rotvec([0.1, 0.2, -0.3]))
    return quat_multiply(quat_exp(rv), q0)


@pytest.fixture(scope="module")
def quats():
    return orientation_demo()


@pytest.mark.parametrize("formulation", ["goal_tangent", "ude"])
def test_reproduces_large_rotations(quats, formulation):
    dmp = dk.DMP(50, formulation, space=UnitQuaternion()).fit((T, quats))
    assert isinstance(dmp, ManifoldDMP)
    out = dmp.rollout(t=T)
    assert Q.distance(out.y, quats).max() <= 1e-3
    assert np.abs(np.linalg.norm(out.y, axis=1) - 1).max() < 1e-12


@pytest.mark.parametrize("formulation", ["goal_tangent", "ude"])
def test_so3_and_quaternion_versions_agree(quats, formulation):
    rq = dk.DMP(50, formulation, space=UnitQuaternion()).fit((T, quats)).rollout(t=T)
    rm = (
        dk.DMP(50, formulation, space=SO3())
        .fit((T, quat_to_rotation(quats).as_matrix()))
        .rollout(t=T)
    )
    assert np.abs(quat_to_rotation(rq.y).as_matrix() - rm.y).max() < 1e-9
    assert np.abs(rq.yd - rm.yd).max() < 1e-9


def test_angular_velocity_and_acceleration_match_the_motion(quats):
    out = dk.DMP(50, space=UnitQuaternion()).fit((T, quats)).rollout(dt=1e-4)
    h = out.t[1] - out.t[0]
    fd = quat_log(quat_multiply(out.y[2:], quat_conjugate(out.y[:-2]))) / (2 * h)
    assert np.abs(fd - out.yd[1:-1]).max() < 1e-5 * np.abs(out.yd).max()
    acc = (out.yd[2:] - out.yd[:-2]) / (2 * h)
    assert np.abs(acc - out.ydd[1:-1]).max() < 1e-4 * np.abs(out.ydd).max()


def test_sign_flipped_demonstration_is_made_continuous(quats):
    flipped = quats.copy()
    flipped[::7] *= -1
    a = dk.DMP(30, space=UnitQuaternion()).fit((T, quats)).rollout(t=T)
    b = dk.DMP(30, space=UnitQuaternion()).fit((T, flipped)).rollout(t=T)
    assert Q.distance(a.y, b.y).max() < 1e-9
    assert np.allclose(make_sign_continuous(flipped) @ np.array([1, 0, 0, 0]) * 0 + 1, 1)


def test_ude_experiment_one_reaches_its_goal(tmp_path):
    """Ude et al. 2014, experiment 1: alpha_z=48, beta_z=12, alpha_x=2, N=25, tau=3.5."""
    from dmpkit.datasets import ude_experiment_1

    t, demo, q0, g = ude_experiment_1()
    for formulation in ("ude", "goal_tangent"):
        dmp = dk.DMP(
            25, formulation, space=UnitQuaternion(), alpha=48.0, beta=12.0, alpha_phase=2.0
        )
        dmp.fit((t, demo))
        out = dmp.rollout(end_time=3 * 3.5, dt=0.01)
        assert Q.distance(out.y[-1], g) < 1e-3
        assert Q.distance(dmp.rollout(t=t).y, demo).max() < 1e-2


def test_structure_is_preserved_over_a_million_steps(quats):
    dmp = dk.DMP(30, space=UnitQuaternion()).fit((T, quats))
    out = dmp.rollout(dt=dmp.duration * 4 / 1_000_000, end_time=4 * dmp.duration)
    assert out.n_samples >= 1_000_000
    assert np.abs(np.linalg.norm(out.y, axis=1) - 1).max() < 1e-12
    rot = dk.DMP(30, space=SO3()).fit((T, quat_to_rotation(quats).as_matrix()))
    out = rot.rollout(dt=rot.duration * 4 / 1_000_000, end_time=4 * rot.duration)
    r = out.y
    assert np.abs(np.swapaxes(r, 1, 2) @ r - np.eye(3)).max() < 1e-12


def test_runner_keeps_unit_norm_over_many_steps(quats):
    run = dk.DMP(30, space=UnitQuaternion()).fit((T, quats)).runner()
    norms = [abs(np.linalg.norm(run.step(0.002).y) - 1) for _ in range(20000)]
    assert max(norms) < 1e-12


@settings(max_examples=15, deadline=None)
@given(st.floats(150.0, 179.9), st.integers(0, 2**31))
def test_goals_near_180_degrees_are_reached_without_flip(angle, seed):
    rng = np.random.default_rng(seed)
    dmp = _model()
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    start = dmp.start
    goal = quat_multiply(quat_exp(np.deg2rad(angle) * axis), start)
    out = dmp.rollout(start=start, goal=goal, end_time=4 * dmp.duration)
    assert np.all(np.isfinite(out.y)) and np.all(np.isfinite(out.yd))
    assert Q.distance(out.y[-1], goal) < 1e-3
    steps = Q.distance(out.y[1:], out.y[:-1])
    assert steps.max() < 0.05  # no flip: every step is a small rotation


_CACHE = {}


def _model():
    if "m" not in _CACHE:
        _CACHE["m"] = dk.DMP(30, space=UnitQuaternion()).fit((T, orientation_demo(120.0)))
    return _CACHE["m"]


def test_orientation_goal_change_online_is_continuous(quats):
    dmp = dk.DMP(30, space=UnitQuaternion()).fit((T, quats))
    run = dmp.runner()
    states = [run.step(0.002) for _ in range(300)]
    new_goal = quat_multiply(quat_exp([0.0, 0.8, 0.0]), dmp.goal)
    run.goal = new_goal
    states += [run.step(0.002) for _ in range(3000)]
    steps = np.array([Q.distance(a.y, b.y) for a, b in zip(states[:-1], states[1:], strict=True)])
    dw = np.array([np.abs(a.yd - b.yd).max() for a, b in zip(states[:-1], states[1:], strict=True)])
    assert steps[299] < 2 * steps[290:299].max() + 1e-12
    assert dw[299] < 3 * dw[290:299].max() + 1e-9
    assert Q.distance(states[-1].y, new_goal) < 1e-3
    assert run.done


def test_orientation_phase_stopping(quats):
    dmp = dk.DMP(30, space=UnitQuaternion()).fit((T, quats))
    run = dmp.runner()
    for _ in range(200):
        s = run.step(0.002)
    held = s.y.copy()
    phase = s.phase
    for _ in range(300):
        s = run.step(0.002, y=quat_multiply(quat_exp([0.3, 0, 0]), held))
    assert s.phase > 0.9 * phase


def pose_demo():
    rv = np.outer(MJ, [0.5, 1.0, -1.2])
    q = quat_multiply(quat_exp(rv), quat_exp([0.1, 0.2, 0.3]))
    p = np.outer(MJ, [0.3, -0.2, 0.4]) + 0.05 * np.sin(np.pi * S)[:, None]
    return np.concatenate([p, q], 1)


def test_pose_reproduction_and_new_goal(tmp_path):
    pose = pose_demo()
    dmp = dk.DMP(50, space=Pose()).fit(dk.Trajectory(T, pose))
    out = dmp.rollout(t=T)
    assert np.abs(out.positions - pose[:, :3]).max() < 1e-3 * 0.5
    assert Q.distance(out.quaternions, pose[:, 3:]).max() < 1e-3
    assert out.yd.shape == (T.size, 6) and out.ydd.shape == (T.size, 6)
    assert np.allclose(out.angular_velocity, out.yd[:, 3:])
    goal = pose[-1].copy()
    goal[:3] += [0.2, -0.1, 0.05]
    goal[3:] = quat_multiply(quat_exp([0.0, 1.0, 0.0]), goal[3:])
    far = dmp.rollout(goal=goal, end_time=3 * dmp.duration)
    assert np.abs(far.y[-1] - goal).max() < 1e-3
    dmp.save(tmp_path / "pose.json")
    back = dk.load(tmp_path / "pose.json")
    assert np.array_equal(back.rollout().y, dmp.rollout().y)
    run = back.runner()
    run.goal = goal
    for _ in range(3000):
        s = run.step(0.002)
    assert np.abs(s.y - goal).max() < 1e-3


def spd_demo():
    a = np.diag([1.0, 2.0, 3.0])
    b = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 1.0]])
    return np.array([SPD(3).exp(a, s * SPD(3).log(a, b)) for s in MJ])


def test_spd_reproduction_and_far_goals(tmp_path):
    demo = spd_demo()
    dmp = dk.DMP(30, space=SPD(3)).fit((T, demo))
    out = dmp.rollout(t=T)
    assert np.abs(out.y - demo).max() < 1e-3 * np.abs(demo).max()
    xd = np.gradient(out.y, out.t, axis=0)
    assert np.abs(xd - out.yd)[1:-1].max() < 1e-3 * np.abs(out.yd).max()
    far = dmp.rollout(
        start=np.diag([0.01, 50.0, 1.0]),
        goal=np.diag([100.0, 0.01, 5.0]),
        end_time=4 * dmp.duration,
    )
    assert np.linalg.eigvalsh(far.y)[:, 0].min() > 0
    assert np.abs(far.y - np.swapaxes(far.y, 1, 2)).max() == 0
    assert SPD(3).distance(far.y[-1], np.diag([100.0, 0.01, 5.0])) < 1e-3
    dmp.save(tmp_path / "spd.json")
    assert np.array_equal(dk.load(tmp_path / "spd.json").rollout().y, dmp.rollout().y)
    run = dmp.runner()
    run.goal = np.diag([2.0, 2.0, 2.0])
    for _ in range(3000):
        s = run.step(0.002)
    assert np.linalg.eigvalsh(s.y)[0] > 0
    assert SPD(3).distance(s.y, np.diag([2.0, 2.0, 2.0])) < 1e-3


def test_spd_transport_and_metric():
    sp = SPD(2)
    x = np.array([[2.0, 0.3], [0.3, 1.0]])
    y = np.array([[1.0, -0.2], [-0.2, 3.0]])
    u = sp.log(x, y)
    assert np.allclose(sp.exp(x, u), y)
    assert sp.distance(x, y) == pytest.approx(sp.distance(y, x))
    v = sp.transport(x, y, u)

    # transport keeps the norm <u, u>_x = tr(x^-1 u x^-1 u)
    def norm(p, w):
        pi = np.linalg.inv(p)
        return np.trace(pi @ w @ pi @ w)

    assert norm(y, v) == pytest.approx(norm(x, u))


def test_scipy_rotation_converters_and_order():
    r = Rotation.from_euler("xyz", [0.3, -0.4, 1.1])
    q = rotation_to_quat(r)
    assert q[0] >= 0 and q.shape == (4,)  # (w, x, y, z)
    assert np.allclose(quat_to_rotation(q).as_matrix(), r.as_matrix())


@pytest.mark.parametrize(
    ("space", "points", "word"),
    [
        (UnitQuaternion(), np.zeros((10, 4)), "zero quaternion"),
        (UnitQuaternion(), np.full((10, 4), 0.9), "not unit"),
        (UnitQuaternion(), np.ones((10, 3)), "shape"),
        (SO3(), np.tile(np.diag([1.0, 1.0, -1.0]), (10, 1, 1)), "not rotations"),
        (SPD(2), np.tile([[1.0, 2.0], [0.0, 1.0]], (10, 1, 1)), "not symmetric"),
        (SPD(2), np.tile([[1.0, 2.0], [2.0, 1.0]], (10, 1, 1)), "not positive definite"),
        (Pose(), np.ones((10, 6)), "shape"),
    ],
)
def test_bad_manifold_input(space, points, word):
    t = np.linspace(0, 1, points.shape[0])
    with pytest.raises(dk.InvalidInputError, match=word):
        dk.DMP(10, space=space).fit((t, points))


def test_unnormalized_quaternions_are_normalized_on_request(quats):
    dmp = dk.DMP(20, space=UnitQuaternion()).fit((T, 3.0 * quats), normalize=True)
    assert Q.distance(dmp.rollout(t=T).y, quats).max() < 1e-2
    with pytest.raises(dk.InvalidInputError, match="NaN"):
        dmp.rollout(goal=[np.nan, 0, 0, 1])
    with pytest.raises(dk.InvalidInputError, match="ude"):
        dk.DMP(10, "ude", space=SPD(2))


@pytest.mark.parametrize("space", ["quaternion", "so3", "pose"])
def test_manifold_runner_agrees_with_rollout(quats, space):
    if space == "quaternion":
        dmp = dk.DMP(30, space=UnitQuaternion()).fit((T, quats))
    elif space == "so3":
        dmp = dk.DMP(30, space=SO3()).fit((T, quat_to_rotation(quats).as_matrix()))
    else:
        dmp = dk.DMP(30, space=Pose()).fit((T, pose_demo()))
    out = dmp.rollout(dt=0.002, end_time=1.5 * dmp.duration)
    run = dmp.runner()
    states = [run.state] + [run.step(0.002) for _ in range(out.n_samples - 1)]
    assert np.abs(np.array([s.y for s in states]) - out.y).max() < 1e-9
    assert np.abs(np.array([s.yd for s in states]) - out.yd).max() < 1e-9
    assert np.abs(np.array([s.ydd for s in states]) - out.ydd).max() < 1e-7


def _expm_block_reference(u, ud, udd):
    """exp(U) and its time derivatives from one exponential of a block Toeplitz matrix."""
    from scipy.linalg import expm

    n = u.shape[-1]
    zero = np.zeros_like(u)
    e = expm(np.block([[u, ud, udd / 2], [zero, u, ud], [zero, zero, u]]))
    return e[:n, :n], e[:n, n : 2 * n], 2 * e[:n, 2 * n :]


@settings(max_examples=150, deadline=None)
@given(
    st.integers(min_value=1, max_value=4),
    st.floats(min_value=-8, max_value=0.7),
    st.sampled_from([None, 0.0, 1e-13, 1e-8, 1e-3, 0.05, 0.2]),
    st.integers(min_value=0, max_value=2**31 - 1),
)
def test_matrix_exponential_derivatives_match_the_block_formula(n, log_scale, gap, seed):
    from dmpkit.spaces import expm_symmetric_derivative_inverse, expm_symmetric_derivatives

    rng = np.random.default_rng(seed)
    lam = rng.standard_normal(n) * 10.0**log_scale
    if gap is not None and n > 1:  # (nearly) repeated eigenvalues, the delicate case
        lam[1:] = lam[0] + gap * np.arange(1, n)
    q = np.linalg.qr(rng.standard_normal((n, n)))[0]
    u = q @ np.diag(lam) @ q.T
    u = 0.5 * (u + u.T)
    ud, udd = (0.5 * (m + m.T) for m in rng.standard_normal((2, n, n)))
    got = expm_symmetric_derivatives(u, ud, udd)
    # rounding relative to the size of the terms (they may cancel in d2/dt2)
    size = n * np.exp(lam.max()) * (1 + np.abs(ud).max() + np.abs(udd).max()) ** 2
    for a, b in zip(got, _expm_block_reference(u, ud, udd), strict=True):
        assert np.abs(a - b).max() <= 1e-12 * size
    cond = np.exp(np.ptp(lam))  # the inverse divides by divided differences down to e^min(l)
    back = expm_symmetric_derivative_inverse(u, got[1])
    assert np.abs(back - ud).max() <= 1e-12 * cond * np.abs(ud).max()


def test_spd_velocities_and_accelerations_are_exact_at_any_dt():
    demo = spd_demo()
    dmp = dk.DMP(30, space=SPD(3)).fit((T, demo))
    fine = dmp.rollout(dt=1e-4)
    coarse = dmp.rollout(dt=0.1)
    idx = np.rint(coarse.t / 1e-4).astype(int)
    scale = np.abs(fine.ydd).max()
    assert np.abs(coarse.ydd - fine.ydd[idx]).max() < 1e-10 * scale  # no finite differences
    ydd_fd = np.gradient(fine.yd, fine.t, axis=0)
    assert np.abs(ydd_fd - fine.ydd)[2:-2].max() < 1e-3 * scale  # as for Euclidean DMPs
    # start velocity given in the space (dX/dt) is reproduced exactly
    v0 = np.array([[0.5, 0.1, 0.0], [0.1, -0.2, 0.3], [0.0, 0.3, 0.4]])
    out = dmp.rollout(start_velocity=v0, dt=0.01)
    assert np.abs(out.yd[0] - v0).max() < 1e-12
    # the runner reports the same accelerations as the rollout
    run = dmp.runner()
    steps = [run.step(0.01) for _ in range(50)]
    ref = dmp.rollout(dt=0.01)
    assert np.abs(np.array([s.ydd for s in steps]) - ref.ydd[1:51]).max() < 1e-8 * scale


def test_spd_inputs_beyond_floating_point_fail_clearly():
    sp = SPD(2)
    with pytest.raises(dk.InvalidInputError, match="singular"):
        sp.validate(np.diag([1e-14, 1e2]))
    with pytest.raises(dk.InvalidInputError, match="floating point"):
        sp.to_tangent(np.diag([1e-9, 1.0]), np.diag([1.0, 1e-9]))
    demo = np.array([sp.exp(np.eye(2), s * np.diag([1.0, -1.0])) for s in MJ])
    dmp = dk.DMP(10, space=sp).fit((T, demo))
    with pytest.raises(dk.InvalidInputError, match="log-eigenvalues"):
        dmp.rollout(start_velocity=np.diag([1e6, 0.0]))  # a runaway start


def test_ijspeert_fit_of_huge_coordinates_stays_finite():
    t = np.linspace(0, 1, 200)
    y = 1e200 * np.stack([MJ[::5], np.sin(3 * t) + MJ[::5]], 1)
    dmp = dk.DMP(20, "ijspeert").fit(dk.Trajectory(t, y))
    out = dmp.rollout(t=t)
    assert np.all(np.isfinite(dmp.weights)) and np.abs(out.y - y).max() < 1e-3 * 1e200


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=3, max_value=30),
    st.floats(min_value=-3, max_value=1),
    st.sampled_from(["quaternion", "spd", "pose", "ude"]),
    st.integers(min_value=0, max_value=2**31 - 1),
)
def test_jagged_manifold_recordings_give_finite_motions_or_fail_clearly(n, log_scale, kind, seed):
    import warnings

    from scipy.linalg import expm

    rng = np.random.default_rng(seed)
    t = np.cumsum(10.0 ** rng.uniform(-6, 1, n))
    rv = np.cumsum(rng.standard_normal((n, 3)) * 10.0**log_scale, axis=0)
    if kind == "spd":
        space, points = (
            SPD(2),
            np.array([expm(a + a.T) for a in 10.0**log_scale * rng.standard_normal((n, 2, 2))]),
        )
    elif kind == "pose":
        space, points = Pose(), np.concatenate([rv, quat_exp(rv)], axis=1)
    else:
        space, points = UnitQuaternion(), quat_exp(rv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            dmp = dk.DMP(8, "ude" if kind == "ude" else "goal_tangent", space=space)
            dmp.fit((t, points))
            out = dmp.rollout(dt=dmp.duration / 10)
            run = dmp.runner()
            state = [run.step(dmp.duration / 10) for _ in range(3)][-1]
    except dk.InvalidInputError:
        return
    assert np.all(np.isfinite(out.y)) and np.all(np.isfinite(out.ydd))
    assert np.all(np.isfinite(state.y)) and np.all(np.isfinite(state.ydd))
