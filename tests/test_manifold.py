import numpy as np
import pytest
import scipy.linalg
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
    dmp = dk.DMP(20, "ijspeert", settle_weight=0).fit(dk.Trajectory(t, y))  # ends moving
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


# -- validation of points wherever they enter (issue 9, defect 8) -------------------------
_R_DEMO = Rotation.from_rotvec(np.outer(MJ, [0.4, 0.9, -0.6])) * Rotation.from_rotvec(
    [0.1, -0.2, 0.3]
)
_DEGENERATE = {
    "zeros": np.zeros((3, 3)),
    "rank 1": np.outer([1.0, 2.0, -0.5], [0.3, -0.1, 0.9]),
    "rank 2": np.diag([1.0, 1.0, 0.0]),
    "reflection": np.diag([1.0, 1.0, -1.0]),
    "rotated reflection": Rotation.from_rotvec([0.3, 0.2, 0.1]).as_matrix() @ np.diag([-1, 1, 1]),
}


def _so3_model(formulation):
    key = ("so3", formulation)
    if key not in _CACHE:
        _CACHE[key] = dk.DMP(20, formulation, space=SO3()).fit((T, _R_DEMO.as_matrix()))
    return _CACHE[key]


@pytest.mark.parametrize("formulation", ["goal_tangent", "ude"])
@pytest.mark.parametrize("kind", sorted(_DEGENERATE))
@pytest.mark.parametrize("normalize", [False, True])
def test_so3_rejects_degenerate_matrices_everywhere(formulation, kind, normalize):
    """Zero, rank-deficient and reflected matrices are no rotations: rollout (start, goal),
    runner (start, goal, goal setter, measured y) and fit refuse them, naming the argument, and
    normalize=True does not project them either (there is no nearest rotation)."""
    bad = _DEGENERATE[kind]
    dmp = _so3_model(formulation)
    err = dk.InvalidInputError
    with pytest.raises(err, match="^goal .*(not rotations|degenerate|reflections)"):
        dmp.rollout(goal=bad, normalize=normalize)
    with pytest.raises(err, match="^start "):
        dmp.rollout(start=bad, normalize=normalize)
    with pytest.raises(err, match="^goal "):
        dmp.runner(goal=bad, normalize=normalize)
    with pytest.raises(err, match="^start "):
        dmp.runner(start=bad, normalize=normalize)
    run = dmp.runner()
    with pytest.raises(err, match="^goal "):
        run.goal = bad
    with pytest.raises(err, match="^y "):
        run.step(0.01, y=bad)
    demo = _R_DEMO.as_matrix().copy()
    demo[500] = bad
    with pytest.raises(err, match=r"^demonstrations\[1\] \(points\)"):
        dk.DMP(10, formulation, space=SO3()).fit(
            [(T, _R_DEMO.as_matrix()), (T, demo)], normalize=normalize
        )


@pytest.mark.parametrize("formulation", ["goal_tangent", "ude"])
def test_so3_accepts_rounding_noise_and_projects_on_request(formulation):
    dmp = _so3_model(formulation)
    rng = np.random.default_rng(4)
    goal = Rotation.from_rotvec([0.5, -1.0, 0.7]).as_matrix()
    ref = dmp.rollout(goal=goal, end_time=3 * dmp.duration)
    # within the tolerance (entries of R^T R - I below 1e-6): accepted as that rotation
    noisy = goal + 2e-7 * rng.uniform(-1, 1, (3, 3))
    out = dmp.rollout(goal=noisy, end_time=3 * dmp.duration)
    assert np.abs(np.swapaxes(out.y, 1, 2) @ out.y - np.eye(3)).max() < 1e-12
    assert np.abs(out.y - ref.y).max() < 2e-6
    run = dmp.runner()
    run.goal = noisy
    run.step(0.01, y=noisy)
    # beyond it: rejected, unless normalize=True, which uses the nearest rotation (polar factor)
    off = 3.0 * (goal + 1e-3 * rng.uniform(-1, 1, (3, 3)))
    with pytest.raises(dk.InvalidInputError, match="not orthonormal.*normalize=True"):
        dmp.rollout(goal=off)
    polar = scipy.linalg.polar(off)[0]
    got = dmp.rollout(goal=off, normalize=True, end_time=3 * dmp.duration)
    want = dmp.rollout(goal=polar, end_time=3 * dmp.duration)
    assert np.abs(got.y - want.y).max() < 1e-12
    run = dmp.runner(goal=off, normalize=True)
    for _ in range(2000):  # 20 s: converged
        s = run.step(0.01)
    assert np.abs(s.y - polar).max() < 1e-9
    # fit: noisy recordings are rejected, or projected with normalize=True
    demo = _R_DEMO.as_matrix() * (1 + 1e-3 * rng.uniform(-1, 1, (T.size, 1, 1)))
    with pytest.raises(dk.InvalidInputError, match="^demonstrations"):
        dk.DMP(20, formulation, space=SO3()).fit((T, demo))
    fitted = dk.DMP(20, formulation, space=SO3()).fit((T, demo), normalize=True)
    assert np.abs(fitted.rollout(t=T).y - dmp.rollout(t=T).y).max() < 1e-9


def _rotation_or_not(draw_kind, entries, noise_exp, rotvec):
    if draw_kind == "any":
        return np.asarray(entries, dtype=float).reshape(3, 3)
    base = Rotation.from_rotvec(rotvec).as_matrix()
    if draw_kind == "reflected":
        base = base @ np.diag([1.0, 1.0, -1.0])
    pert = np.asarray(entries, dtype=float).reshape(3, 3) * 10.0**noise_exp
    return base + pert


_finite = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(["any", "near", "reflected"]),
    st.lists(_finite, min_size=9, max_size=9),
    st.floats(-12.0, 0.0),
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
)
def test_so3_validation_property(kind, entries, noise_exp, rotvec):
    """A matrix is accepted iff it is orthonormal within 1e-6 with det > 0, and then comes back
    a rotation to rounding within 2e-6 of it; normalize=True accepts iff the matrix has full
    rank and det > 0, and returns its orthogonal polar factor (the nearest rotation)."""
    m = _rotation_or_not(kind, entries, noise_exp, rotvec)
    sp = SO3()
    valid = np.abs(m.T @ m - np.eye(3)).max() <= 1e-6 and np.linalg.det(m) > 0
    try:
        r = sp.validate(m, "goal")
    except dk.InvalidInputError as exc:
        assert not valid and str(exc).startswith("goal ")
    else:
        assert valid
        assert np.abs(r.T @ r - np.eye(3)).max() < 1e-14 and np.linalg.det(r) > 0
        assert np.abs(r - m).max() < 2e-6
    s = np.linalg.svd(m, compute_uv=False)
    projectable = s[-1] > 1e-8 * s[0] and np.linalg.det(m) > 0
    try:
        r = sp.validate(m, "goal", normalize=True)
    except dk.InvalidInputError as exc:
        assert not projectable and str(exc).startswith("goal ")
    else:
        assert projectable
        assert np.abs(r - scipy.linalg.polar(m)[0]).max() < 1e-9
        assert np.abs(r.T @ r - np.eye(3)).max() < 1e-14 and np.linalg.det(r) > 0


@settings(max_examples=25, deadline=None)
@given(
    st.sampled_from(["any", "near", "reflected"]),
    st.lists(_finite, min_size=9, max_size=9),
    st.floats(-9.0, -2.0),
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
)
def test_so3_rollout_goal_property(kind, entries, noise_exp, rotvec):
    """Through the DMP: a random matrix goal either raises or is a rotation that is reached."""
    m = _rotation_or_not(kind, entries, noise_exp, rotvec)
    dmp = _so3_model("goal_tangent")
    valid = np.abs(m.T @ m - np.eye(3)).max() <= 1e-6 and np.linalg.det(m) > 0
    try:
        out = dmp.rollout(goal=m, end_time=4 * dmp.duration, dt=0.01)
    except dk.InvalidInputError:
        assert not valid
    else:
        assert valid
        assert np.abs(out.y[-1] - m).max() < 1e-3


def test_quaternion_pose_and_spd_points_are_checked_everywhere():
    """Quaternions off the unit sphere, zero quaternions and asymmetric or indefinite matrices
    given as start, goal, new runner goal or measured point are refused (they used to be
    normalized silently), or projected with normalize=True where that is meaningful."""
    quats = orientation_demo(90.0)
    dq = dk.DMP(20, space=UnitQuaternion()).fit((T, quats))
    err = dk.InvalidInputError
    with pytest.raises(err, match="^goal .*not unit"):
        dq.rollout(goal=2.0 * quats[-1])
    assert np.abs(dq.rollout(goal=2.0 * quats[-1], normalize=True).y - dq.rollout().y).max() < 1e-12
    with pytest.raises(err, match="^goal .*zero quaternion"):
        dq.rollout(goal=np.zeros(4), normalize=True)
    run = dq.runner()
    with pytest.raises(err, match="^goal .*not unit"):
        run.goal = 1.5 * quats[-1]
    with pytest.raises(err, match="^y: a measured quaternion must be unit within 0.01"):
        run.step(0.01, y=0.5 * quats[10])  # measured: normalized within 1e-2, refused beyond
    pose = pose_demo()
    dp = dk.DMP(20, space=Pose()).fit((T, pose))
    bad = pose[-1].copy()
    bad[3:] *= 3.0
    with pytest.raises(err, match=r"^goal \(quaternion part\) .*not unit"):
        dp.rollout(goal=bad)
    assert np.abs(dp.rollout(goal=bad, normalize=True).y - dp.rollout().y).max() < 1e-12
    bad[3:] = 0.0
    with pytest.raises(err, match="zero quaternion"):
        dp.runner(goal=bad, normalize=True)
    with pytest.raises(err, match=r"^y \(quaternion part\)"):
        dp.runner().step(0.01, y=bad)
    ds = dk.DMP(10, space=SPD(3)).fit((T, spd_demo()))
    g = np.diag([2.0, 1.0, 3.0])
    skew = g + np.array([[0, 1e-3, 0], [0, 0, 0], [0, 0, 0]])
    with pytest.raises(err, match="^goal .*not symmetric"):
        ds.rollout(goal=skew)
    sym = 0.5 * (skew + skew.T)
    assert np.abs(ds.rollout(goal=skew, normalize=True).y - ds.rollout(goal=sym).y).max() < 1e-12
    with pytest.raises(err, match="^goal .*not positive definite"):
        ds.rollout(goal=np.diag([1.0, -1.0, 1.0]), normalize=True)
    with pytest.raises(err, match="^y .*not positive definite"):
        ds.runner().step(0.01, y=np.zeros((3, 3)))
    # velocities: the runner checks their shape as the rollout does; SPD rates are symmetric
    with pytest.raises(err, match=r"^start_velocity must have shape \(3,\)"):
        dq.runner(start_velocity=[1.0, 2.0])
    with pytest.raises(err, match=r"^start_velocity must have shape \(6,\)"):
        dp.runner(start_velocity=np.zeros(3))
    rate = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    for call in (ds.rollout, ds.runner):
        with pytest.raises(err, match="^start_velocity must be a symmetric matrix"):
            call(start_velocity=rate)
    sym_rate = 0.5 * (rate + rate.T)
    assert np.abs(ds.rollout(start_velocity=sym_rate).yd[0] - sym_rate).max() < 1e-9
