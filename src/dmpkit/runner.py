"""Closed-loop execution of a DMP, one control tick at a time.

The nominal step is the exact propagator of :mod:`dmpkit.dynamics` and agrees with
:meth:`DMP.rollout` to rounding:

    X_{k+1} = Phi(h) (X_k - X_u(theta_k)) + X_u(theta_{k+1}),     h = dt / tau,

with ``X = [y - g, z]`` and ``X_u`` the tabulated zero-state response to the learned forcing.

Two things make the system leave that path, and then each step is the exact discretization of
the augmented linear system ``[y - g_new, z, g - g_new]`` with a first-order hold on the forcing
evaluated at the current phase (its error is the hold's, second order in ``dt``: a robot
that tracks the command exactly and is fed back every step follows the rollout to 2.7e-6 of
the extent at dt 1 ms, 4.4e-5 at 4 ms and 2.7e-4 at 10 ms on a smooth 3-D reach, against
~1e-13 on the nominal path):

* Goal filter (Ijspeert et al. 2013, Eq. 2.11 area): after ``runner.goal = g_new`` the goal
  moves as ``tau g' = alpha_g (g_new - g)``, so position, velocity and acceleration stay
  continuous. When ``g`` has converged the nominal path resumes.
* Phase stopping with temporal coupling: when the caller passes the measured position
  ``y_meas`` (see below).

Phase stopping
--------------
Ijspeert et al. 2013 (section 3.2) slow the phase and pull the commanded position towards the
measured one,

    tau x' = -alpha_x x / (1 + alpha_px |y_meas - y|^2),     tau y' = z + alpha_py (y_meas - y),

but leave the transformation system running: while the robot is held, ``z`` settles at
``(K (g - y) + u) / D`` and the pull only balances it, so the command stays about
``z / alpha_py`` (9-15 % of the extent with the default gains) ahead of the robot, and on
release ``yd = z / tau`` jumps. dmpkit slows the *whole* system by one factor, as the temporal
coupling of Karlsson, Bagge Carlson, Robertsson and Johansson (2017, "Two-degree-of-freedom
control for trajectory tracking and perturbation recovery during execution of dynamical
movement primitives", IFAC World Congress), ``tau_a = tau / s``:

    dtheta/dt' = s,    dz/dt' = s (K (g - y) - D z + u(theta)),    dy/dt' = s z + alpha_py e,

with ``t' = t / tau``, ``e = y_meas - y`` and the goal filter also in the slowed time. The pull
acts in real time, so a held robot is caught up with at the rate ``alpha_py`` while the
movement waits. The slow-down factor is Ijspeert's, on the error against where the movement
would be had the pull not acted:

    s = 1 / (1 + alpha_px |e - sigma|^2),      dsigma/dt' = -alpha_py e - lambda sigma,

``sigma`` the displacement the pull has taken off the command, forgotten at the rate
``lambda`` (``recovery_rate``). Without it the pull would hide the tracking error it removes
and the phase would run on (``s`` of about 0.2 for a held robot at 2 % of the extent); with it
a held robot stops the phase (``s`` falls as the pull accumulates), the command stays within
2 % of the extent of the robot (the largest gap right after it is stopped, then a few tenths
of a percent), and after release ``s`` recovers as ``sigma`` fades (time constant about
``tau / lambda``), so the movement resumes from the robot's position without a jump in
position; the velocity steps by ``s z / tau`` at most (3-6 % of the peak speed for a robot
that is back on its command within one step, less for a real one). The price: a robot that
lags behind its command also accumulates ``sigma``, so it slows the movement more than the
plain Ijspeert scheme does (``bench/closed_loop.py``).
Tracking perfectly (``e = 0``, ``sigma = 0``) gives ``s = 1`` and leaves the movement
unchanged. The error and ``s`` are held over each control step; the state advance is the exact
step of the unslowed system blended with the state, ``X + s (X_free - X)`` (first order in
``(1 - s) h``, exact at ``s = 1`` and ``s = 0``, stable for every ``s``), so the step uses the
same fixed matrices as every other step: one ``6 x 11`` matrix, a polynomial in ``s``.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from typing import NamedTuple

import numpy as np

from ._checks import as_array, as_point, positive, seconds
from .couplings import Context, Coupling, check_measurements, measurements_read
from .dynamics import polynomial_input_matrices, transition
from .errors import InvalidInputError

try:  # the lean steps in C (optional: the numpy and plain-float paths below otherwise)
    from . import _rotation_kernel as _rk
except ImportError:  # pragma: no cover - built by setup.py where a C compiler is found
    _rk = None

__all__ = ["Runner", "State"]


class State(NamedTuple):
    """The DMP's output at one instant (an immutable named tuple: ``t, phase, y, yd, ydd``;
    a tuple because it is made every control step and tuples are the cheapest to make).

    Attributes
    ----------
    t : float
        Time since the start in seconds.
    phase : float
        Phase ``x`` in (0, 1].
    y, yd, ydd : ndarray, shape (D,)
        Commanded position, velocity and acceleration.
    """

    t: float
    phase: float
    y: np.ndarray
    yd: np.ndarray
    ydd: np.ndarray


def feedback_gains(extent, alpha, phase_stop_gain=None, position_gain=None):
    """Validated ``(phase_stop_gain, position_gain)`` with their defaults ``1e4 / extent^2``
    and ``alpha`` (see :class:`Runner`)."""
    stop = (
        1e4 / extent**2
        if phase_stop_gain is None
        else positive(phase_stop_gain, "phase_stop_gain", allow_zero=True)
    )
    pull = (
        alpha
        if position_gain is None
        else positive(position_gain, "position_gain", allow_zero=True)
    )
    return stop, pull


def recovery(value) -> float:
    """Validated ``recovery_rate`` (``lambda`` of the phase stopping, see the module notes)."""
    return 2.0 if value is None else positive(value, "recovery_rate")


def steps_until(runner, dt, end_time=None) -> list:
    """The runner's current state and those of steps of ``dt`` without feedback until
    ``end_time`` (default: its duration)."""
    dt = seconds(dt, "dt")
    end = runner.duration if end_time is None else seconds(end_time, "end_time")
    n = int(math.floor((end - runner.t) / dt + 1e-7))
    return [runner.state] + [runner.step(dt) for _ in range(n)]


class Runner:
    """Step a fitted DMP online.

    Usually made by :meth:`DMP.runner`. Arguments default to the DMP's demonstration values.

    Parameters
    ----------
    dmp : DMP
    start, goal, start_velocity : array_like, shape (D,), optional
    duration : float, optional
    phase_stop_gain : float, optional
        ``alpha_px`` in ``tau x' = -alpha_x x / (1 + alpha_px |y_meas - y|^2)``. Default
        ``1e4 / extent^2``: a tracking error of 1 % of the movement's extent halves the phase
        speed, 10 % slows it a hundredfold.
    position_gain : float, default ``dmp.alpha``
        ``alpha_py`` in ``dy/dt' = s z + alpha_py (y_meas - y)``: pulls the commanded position
        towards the measured one while the robot is held, so that it does not run away from a
        blocked robot (and the robot does not jump when released). 0 disables it. Acts only in
        steps that pass ``y``; the tracking error is held over each step, so a robot that
        tracks perfectly leaves the movement unchanged. Per step the pull is limited to
        ``alpha_py * dt / tau <= 1`` (at most closing the whole error), which keeps the loop
        stable at any control rate.
    recovery_rate : float, default 2
        ``lambda`` (per duration): the rate at which the displacement absorbed by the pull is
        forgotten, so the time constant of the phase's recovery after a held robot is released
        is about ``tau / lambda``. Smaller holds the phase more firmly (and slows a robot that
        lags behind its command more); see the module notes.
    couplings : Coupling or sequence of Coupling, optional
        Coupling terms (see :mod:`dmpkit.couplings`); assign :attr:`couplings` a new list
        between steps to change them.
    weights : array_like, shape (N, D), optional
        Weights to run instead of the DMP's.
    """

    def __init__(
        self,
        dmp,
        start=None,
        goal=None,
        duration=None,
        *,
        start_velocity=None,
        phase_stop_gain: float | None = None,
        position_gain: float | None = None,
        recovery_rate: float | None = None,
        couplings=(),
        weights=None,
    ):
        dmp._require_fitted()
        n = dmp.n_dims
        self.dmp = dmp
        self.duration = dmp.duration if duration is None else seconds(duration, "duration")
        self._y0 = dmp.start.copy() if start is None else as_point(start, "start", n).copy()
        g = dmp.goal.copy() if goal is None else as_point(goal, "goal", n).copy()
        if start_velocity is None:
            v0 = dmp.start_velocity * (dmp.duration / self.duration)
        else:
            v0 = as_point(start_velocity, "start_velocity", n)
        scale = max(dmp.extent, 1e-12)
        self.phase_stop_gain, self.position_gain = feedback_gains(
            scale, dmp.alpha, phase_stop_gain, position_gain
        )
        self.recovery_rate = recovery(recovery_rate)
        self._lag = None  # sigma: the displacement the pull has absorbed (None: zero)
        self._powers = np.ones(4)  # 1, s, s^2, s^3 of the temporally coupled step
        self._tol = 1e-12 * scale
        self._n = n
        table = dmp.table
        self._table = table
        self._stiffness = dmp.stiffness
        self._damping = dmp.damping
        self._alpha_x = dmp.alpha_phase
        self._alpha_g = dmp.alpha_goal
        self._pastor = dmp.formulation == "pastor"
        self._direct = dmp.formulation == "final_velocity"  # u = f: no amplitude, no phase term
        if weights is None:
            self._weights = dmp.weights.copy()
        else:
            w = as_array(weights, "weights", ndim=2)
            if w.shape != dmp.weights.shape:
                raise InvalidInputError(
                    f"weights must have shape {dmp.weights.shape}, got {w.shape}"
                )
            self._weights = w.copy()
        self.couplings = couplings
        self._nodes = table._nodes_list
        # the C kernel's arguments (_rotation_kernel), as memoryviews (reading one exports
        # nothing): the table's nodes and steps; per dt [h, alpha_x, K, C (4, 6, 7)] and M3;
        # the input and combined tables (by identity); the output rows and the homogeneous
        # state it writes in place (read by the other steps, never written or kept by them)
        self._knodes = memoryview(np.ascontiguousarray(table.nodes, dtype=float))
        self._ksteps = memoryview(np.ascontiguousarray(table.steps, dtype=float))
        self._kctx = self._km3 = self._kmm = None
        self._kuin = self._kuin_of = self._kcomb = self._kcomb_of = None
        self._kout = np.empty((3, n))
        self._khom = np.empty((3, n))
        self._kout_v = memoryview(self._kout)
        self._khom_v = memoryview(self._khom)
        self._n_int = len(self._nodes) - 1
        self._steps = table.steps
        self._theta_end = table.theta_end
        self._kd = np.array([-self._stiffness, -self._damping])
        self._inv_tau = 1.0 / self.duration
        self._inv_tau2 = self._inv_tau**2
        self._scale = np.array([1.0, self._inv_tau, self._inv_tau2])[:, None]  # rows y, yd, ydd
        self._uw = self._forcing_table()
        nodes_x = np.exp(-self._alpha_x * table.nodes)  # Hermite pairs of the phase x(theta)
        self._phase_pairs = np.stack(
            [
                nodes_x[:-1],
                -self._alpha_x * nodes_x[:-1],
                nodes_x[1:],
                -self._alpha_x * nodes_x[1:],
            ],
            axis=1,
        )  # (J-1, 4)
        # state: out = [y; yd; ydd] (3, D) and its homogeneous part hom = out - forced
        self.t = 0.0
        self._theta = 0.0
        self._g = g  # current (filtered) goal
        self._g_target = g
        self._dt = None
        self._h = 0.0
        # general-step inputs (11, D): [y, -, -, z, sigma, e - sigma, u_a, u_b, g*, acc, g - g*]
        # (see _layout): the step's outputs [y, yd, ydd, z, sigma, y + sigma] are copied back
        # into the first five rows in one go; u_k and u_k+1 take turns in rows 6 and 7
        # (self._slot), so the new forcing is written in place
        self._inp = np.zeros((11, n))
        self._mbuf = np.empty(66)  # the coupled step's matrix, (6, 11) through _mview
        self._mview = self._mbuf.reshape(6, 11)
        self._ysig = None  # y + sigma after a coupled step
        self._inp_goal = None
        self._slot = 0
        self._gap_row = False
        self._err_row = False
        self._acc_row = False
        self._g_buffer = np.empty(n)  # the filtered goal while it moves
        self._shape = (n,)
        self._shape3 = (3, n)
        self._shape5 = (5, n)
        self._shape7 = (7, n)
        self._steps_list = table.steps.tolist()
        self._z = None  # scaled velocity after a general step (differs from tau yd when pulled)
        self._shift = None  # amplitude (g - y0) minus the one the tables hold (moving anchors)
        # the goal filter of the manifold runners in plain floats (_reanchor_moving_floats):
        # the re-anchored state (y, yd, start, shift, goal) as lists until the step, None when
        # the arrays are current; the forcing at the phase of the last such step; lists of
        # the amplitude, of the goal and of the input table's interval in use (by identity)
        self._moving = None
        self._u_carry = None
        # phase stopping in plain floats (_step_measured_lists): (y, z, sigma, y + sigma, u) as
        # lists after such a step, None when the input rows are current
        self._fb = None
        self._zeros = [0.0] * n
        self._amp_of = self._goal_of = self._uin_of = self._uin_at = None
        self._combine()
        x0 = np.stack([self._y0 - g, self.duration * v0])  # (2, D): e = y - g, z
        hom = np.vstack([x0, self._kd @ x0]) * self._scale
        self._hom = hom
        self._out = hom + self._forced(0.0)

    # -- public -------------------------------------------------------------------------
    @property
    def goal(self) -> np.ndarray:
        """The goal the movement converges to. Setting it starts the goal filter."""
        return self._g_target.copy()

    @goal.setter
    def goal(self, value) -> None:
        g = as_point(value, "goal", self._n)
        self._settle()
        if np.array_equal(g, self._g):  # the goal the system sees now: the filter stops here
            if self._g is not self._g_target:
                self._g = self._g_target = g.copy()
                self._combine()  # the nominal path resumes towards this goal
            return
        self._g_target = g.copy()
        self._amp = self._g_target - self._y0
        self._uin = self._input_table()
        self._goal_gap = float(np.max(np.abs(self._g - self._g_target)))
        self._gap_row = False  # the next general step rebuilds g - g* for this target

    @property
    def couplings(self) -> tuple:
        """The coupling terms acting on this runner, a tuple: assign a new list (or one
        coupling) to change them; each is checked then."""
        return tuple(self._couplings)

    @couplings.setter
    def couplings(self, value) -> None:
        if value is None:
            items = []
        elif isinstance(value, Coupling):
            items = [value]  # one coupling given without a list
        elif isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
            raise InvalidInputError(
                f"couplings must be a Coupling or a list of them, got a {type(value).__name__}"
            )
        else:
            items = list(value)
        for k, c in enumerate(items):
            if not isinstance(c, Coupling):
                raise InvalidInputError(f"couplings[{k}] is a {type(c).__name__}, not a Coupling")
            c.check(self._n)
        self._couplings = items
        self._reads = measurements_read(items)  # measurement names they read (None: any)
        # dmpkit's own couplings return valid arrays; only user code is checked every step
        self._trusted = all(getattr(type(c), "_trusted", False) for c in items)
        # couplings with a position/velocity shortcut (lists of floats in, D floats out) and
        # no phase rate skip the Context
        fast = [getattr(c, "_fast_lists", None) for c in items]
        plain_rate = all(type(c).phase_rate is Coupling.phase_rate for c in items)
        self._fast_couplings = fast if items and plain_rate and all(fast) else None

    @property
    def current_goal(self) -> np.ndarray:
        """The filtered goal ``g`` the transformation system sees right now."""
        return self._g.copy()

    @property
    def phase(self) -> float:
        return math.exp(-self._alpha_x * self._theta)

    @property
    def state(self) -> State:
        out = self._out
        return State(self.t, self.phase, out[0].copy(), out[1].copy(), out[2].copy())

    @property
    def done(self) -> bool:
        """True once the phase has decayed (``t >= duration``) and the state has converged
        to the goal (within 1e-3 of the extent, velocity within 1e-3 extent / duration)."""
        tol = 1e-3 * max(self.dmp.extent, 1e-12)
        return (
            self._theta >= 1.0
            and float(np.max(np.abs(self._out[0] - self._g_target))) <= tol
            and float(np.max(np.abs(self._out[1]))) * self.duration <= tol
        )

    def step(self, dt: float, y=None, **measurements) -> State:
        """Advance by ``dt`` seconds and return the new state.

        Parameters
        ----------
        dt : float
            Control period in seconds (may change from call to call).
        y : array_like, shape (D,), optional
            Measured position of the robot. Enables phase stopping (see the class notes).
        **measurements
            Other measurements for the couplings, e.g. ``force=F``.
        """
        if measurements and not self._couplings:  # read by nothing: a typo, or a missing coupling
            check_measurements(self._reads, measurements)
        theta = self._theta + self._h
        if (
            dt == self._dt
            and y is None
            and theta <= self._theta_end
            and self._hom is not None
            and self._g is self._g_target
        ):
            held = None
            if self._couplings:
                fast = self._fast_couplings
                held = self._held  # (4, D): [homogeneous state; coupling term]
                if fast is not None and not measurements:
                    y0, yd0, _ = self._out.tolist()
                    held[3] = fast[0](y0, yd0, self.duration)
                    for f in fast[1:]:
                        held[3] += f(y0, yd0, self.duration)
                else:
                    acc, rate = self._couple(None, measurements)
                    if rate != 1.0:
                        return self._step_general(None, measurements, (acc, rate))
                    held[3] = 0.0 if acc is None else acc
            # the nominal step, inlined: Hermite weights of the combined table at theta
            nodes = self._nodes
            i = bisect_right(nodes, theta) - 1
            if i >= self._n_int:
                i = self._n_int - 1
            h = self._steps_list[i]
            s = (theta - nodes[i]) / h
            s2 = s * s
            s3 = s2 * s
            w = np.array(
                (1 - 3 * s2 + 2 * s3, (s - 2 * s2 + s3) * h, 3 * s2 - 2 * s3, (s3 - s2) * h)
            )
            if held is None:
                hom = self._m3 @ self._hom
            else:  # coupling held over the step: exact ZOH response (+ its ydd), one product
                held[:3] = self._hom
                hom = self._m3_held @ held
            out = hom + (w @ self._comb[i]).reshape(self._shape3)
            self._hom = hom
            self._out = out
            self._z = None
            self._theta = theta
            self.t += dt
            return State(self.t, math.exp(-self._alpha_x * theta), out[0], out[1], out[2])
        return self._step_other(dt, y, measurements)

    def _step_other(self, dt, y, measurements) -> State:
        """Every step that is not the plain nominal one (first step, new dt, feedback, goal
        filter, couplings, the tail past the table)."""
        if dt != self._dt:
            self._set_dt(dt)
        if self._moving is not None:  # re-anchored in floats (the manifold runners' goal filter)
            if y is None and self._step_moving_lists(dt) is not None:
                out = self._out
                return State(self.t, self.phase, out[0], out[1], out[2])
            self._settle()
        elif self._fb is not None:  # the lists of a lean phase-stopping step to the arrays
            self._settle()
        if y is not None:
            return self._step_general(self._measured(y), measurements)
        acc = None
        if self._couplings:
            acc, rate = self._couple(None, measurements)
            if rate != 1.0:
                return self._step_general(None, measurements, (acc, rate))
        if self._g is not self._g_target or self._lag is not None or self._shift is not None:
            return self._step_general(None, measurements, (acc, 1.0))
        theta = self._theta + self._h
        if self._hom is None:  # coming from the general path: its z, not tau yd, is the state
            state = self._out.copy()
            if self._z is not None:
                state[1] = self._z * self._inv_tau
            self._hom = state - (
                self._forced(self._theta) if self._theta <= self._theta_end else self._rest
            )
        if theta > self._theta_end and self._theta <= self._theta_end:
            # entering the tail (phase below 1e-15): the whole state is homogeneous about g
            self._hom = self._hom + self._forced(self._theta) - self._rest
        hom = self._m3 @ self._hom  # (3, D) homogeneous part of [y; yd; ydd]
        if acc is not None:  # a coupling term held over the step: exact ZOH response (+ ydd)
            hom += self._hold_out[:, None] * acc
        out = hom + (self._forced(theta) if theta <= self._theta_end else self._rest)
        self._hom = hom
        self._out = out
        self._z = None
        self._theta = theta
        self.t += dt
        return State(self.t, math.exp(-self._alpha_x * theta), out[0], out[1], out[2])

    def run(self, dt: float, end_time: float | None = None):
        """Step without feedback until ``end_time`` (default: the duration) and return a
        :class:`~dmpkit.trajectory.Trajectory` including the initial state."""
        from .trajectory import Trajectory

        states = steps_until(self, dt, end_time)
        return Trajectory._trusted(
            np.array([s.t for s in states]),
            np.array([s.y for s in states]),
            np.array([s.yd for s in states]),
            np.array([s.ydd for s in states]),
        )

    # -- internals ----------------------------------------------------------------------
    def _set_dt(self, dt):
        dt = seconds(dt, "dt")
        tau = self.duration
        h = dt / tau
        self._dt = dt
        self._h = h
        self._inv_tau = 1.0 / tau
        self._inv_tau2 = 1.0 / tau**2
        phi = transition(self._stiffness, self._damping, h)
        m3 = np.zeros((3, 3))  # propagates [e; z; dz] (dz derived) in scaled units
        m3[:2, :2] = phi
        m3[2, :2] = self._kd @ phi
        sc = self._scale[:, 0]
        self._m3 = (sc[:, None] * m3) / sc[None, :]
        a2 = np.array([[0.0, 1.0], [-self._stiffness, -self._damping]])
        _, hold = polynomial_input_matrices(a2, np.array([0.0, 1.0]), h, 0)
        hold = hold[:, 0]  # response of [e, z] to a unit input held over the step
        self._hold = np.array([hold[0], hold[1], self._kd @ hold]) * sc
        # the same with the instantaneous coupling acceleration in the ydd row (output only:
        # propagation ignores that row)
        self._hold_out = self._hold + np.array([0.0, 0.0, self._inv_tau2])
        # [m3 | hold_out] (3, 4) on [hom; acc] (4, D): the coupled nominal step in one product
        self._m3_held = np.hstack([self._m3, self._hold_out[:, None]])
        self._held = np.zeros((4, self._n))
        self._goal_decay = math.exp(-self._alpha_g * h)
        free = self._general_matrix(h, 0.0)
        pull = min(self.position_gain, 1.0 / h)  # explicit in the error: stable for pull h <= 1
        meas = free if pull == 0 else self._general_matrix(h, pull)
        swap = [0, 1, 2, 3, 4, 5, 7, 6, 8, 9, 10]  # u_k in row 7, u_k+1 in row 6
        free = np.hstack([free, np.zeros((4, 1))])  # sigma (column 8) plays no part
        keep = math.exp(-self.recovery_rate * h)
        gain = -pull * (1.0 - keep) / self.recovery_rate
        coupled = self._coupled_matrix(free, meas, pull, keep, gain)  # (4, 5, 9): powers of s
        free6 = self._layout(np.vstack([free, np.zeros(9), free[0]]))
        self._general = (free6, np.ascontiguousarray(free6[:, swap]))
        # [y, yd, ydd] of the free step on the inputs [y, yd, u_k, u_k+1, g*] (_step_moving_lists)
        moving = free6[:3][:, [0, 3, 6, 7, 8]]
        moving[:, 1] *= tau
        self._moving_matrix = np.ascontiguousarray(moving)
        coupled6 = np.stack(
            [self._layout(np.vstack([c, c[0] + c[4]])) for c in coupled]
        )  # (4, 6, 11)
        self._coupled = tuple(
            np.ascontiguousarray(c.reshape(4, 66)) for c in (coupled6, coupled6[:, :, swap])
        )
        # the same on the inputs [y, z, sigma, e - sigma, u_k, u_k+1, g*] (_step_measured_lists)
        self._coupled7 = np.ascontiguousarray(coupled6[:, :, [0, 3, 4, 5, 6, 7, 8]].reshape(4, 42))
        self._kctx = memoryview(
            np.concatenate([[h, self._alpha_x, self._stiffness], self._coupled7.ravel()])
        )
        self._km3 = memoryview(np.ascontiguousarray(self._m3))
        self._kmm = memoryview(self._moving_matrix)

    @staticmethod
    def _layout(m):
        """Columns ``[y - g*, z, g - g*, u_a, u_b, e, g*, acc, sigma]`` of a step matrix
        rearranged for the inputs ``[y, -, -, z, sigma, e - sigma, u_a, u_b, g*, acc, g - g*]``
        (``y - g* = y - g*`` and ``e = (e - sigma) + sigma`` folded in): (r, 9) -> (r, 11)."""
        out = np.zeros((m.shape[0], 11))
        out[:, 0] = m[:, 0]
        out[:, 3] = m[:, 1]
        out[:, 4] = m[:, 8] + m[:, 5]
        out[:, 5] = m[:, 5]
        out[:, 6] = m[:, 3]
        out[:, 7] = m[:, 4]
        out[:, 8] = m[:, 6] - m[:, 0]
        out[:, 9] = m[:, 7]
        out[:, 10] = m[:, 2]
        return out

    def _general_matrix(self, h, ap):
        """Exact step of ``[y - g*, z, g - g*]`` as one matrix.

        Maps the inputs ``[y - g*, z, g - g*, u_k, u_{k+1}, e_k, g*, acc]`` (8, D) to
        ``[y, yd, ydd, z]`` (4, D) after the step: first-order hold on the forcing ``u``,
        zero-order hold on the tracking error ``e_k = y_meas - y_k`` in
        ``tau y' = z + ap e`` (zero error leaves the movement exactly as it is).
        """
        k, d, ag, tau = self._stiffness, self._damping, self._alpha_g, self.duration
        a3 = np.array([[0.0, 1.0, 0.0], [-k, -d, k], [0.0, 0.0, -ag]])
        phi3, gam = polynomial_input_matrices(a3, np.array([0.0, 1.0, 0.0]), h, 1)
        _, gam_meas = polynomial_input_matrices(a3, np.array([ap, 0.0, 0.0]), h, 0)
        g0, g1 = gam[:, 0], gam[:, 1]  # responses to a constant and to a ramp input
        step = np.zeros((3, 6))
        step[:, 0:3] = phi3
        step[:, 3] = g0 - g1
        step[:, 4] = g1
        step[:, 5] = gam_meas[:, 0]
        e = np.eye(6)
        y_new, z_new = step[0], step[1]
        dz = k * (math.exp(-ag * h) * e[2] - y_new) - d * z_new + e[4]  # dz/dtheta (+ coupling)
        out = np.zeros((4, 8))  # inputs gain a row g*, which only y needs, and a row acc
        out[0, :6] = y_new
        out[0, 6] = 1.0
        out[1, :6] = (z_new + ap * e[5]) / tau
        out[2, :6] = dz / tau**2
        out[3, :6] = z_new
        out[:, 7] = out[:, 3] + out[:, 4]  # a coupling acceleration held over the step
        return out

    def _coupled_matrix(self, free, meas, pull, keep, gain):
        """The temporally coupled step as a polynomial in the slow-down factor ``s``.

        Returns ``C`` (4, 5, 9) with ``sum_p s^p C[p]`` mapping the general-step inputs to
        ``[y, yd, ydd, z, sigma]``: the state (``y`` and ``z``) blended between staying and
        the free step, ``X + s (X_free - X)``, plus the real-time pull ``alpha_py e``; the goal
        offset decays by ``1 + s (exp(-alpha_g h) - 1)``; ``yd = (s z + alpha_py e) / tau`` and
        ``ydd = s^2 (K (g - y) - D z + u + acc) / tau^2`` at the end of the step;
        ``sigma_new = keep sigma + gain e`` (exact for ``e`` held over the step).
        """
        k, d, tau = self._stiffness, self._damping, self.duration
        e = np.eye(9)
        meas = np.hstack([meas, np.zeros((4, 1))])
        sel_y, sel_z = e[0] + e[6], e[1]  # y = (y - g*) + g*, z
        pull_y, pull_z = meas[0] - free[0], meas[3] - free[3]  # response to e (column 5)
        c = np.zeros((4, 5, 9))  # [power, output row, input]
        c[0, 4] = keep * e[8] + gain * e[5]
        c[0, 0] = sel_y + pull_y
        c[1, 0] = free[0] - sel_y
        c[0, 3] = sel_z + pull_z
        c[1, 3] = free[3] - sel_z
        c[0, 1] = pull * e[5] / tau
        c[1, 1] = c[0, 3] / tau
        c[2, 1] = c[1, 3] / tau
        decay = math.exp(-self._alpha_g * self._h)
        dz0 = k * (e[2] - (c[0, 0] - e[6])) - d * c[0, 3] + e[4] + e[7]
        dz1 = k * ((decay - 1.0) * e[2] - c[1, 0]) - d * c[1, 3]
        c[2, 2] = dz0 / tau**2
        c[3, 2] = dz1 / tau**2
        return c

    def _coefficients(self, g):
        amp = g - self._y0
        if self._pastor:
            return np.vstack([self._stiffness * self._weights, -self._stiffness * amp])
        if self._direct:
            return np.vstack([self._weights, np.zeros((1, self._n))])
        return np.vstack([amp * self._weights, np.zeros((1, self._n))])

    def _combine(self):
        """Fold weights, goal and output scaling into one table ``(J-1, 4, 3D)``.

        Interpolating it gives ``[y; yd; ydd]`` of the forced response directly: the goal is
        added to the value slots of the position (the Hermite value weights sum to one).
        """
        table, n = self._table, self._n
        pairs = table._pairs.reshape(-1, 4, 3, table.n_columns)  # (J-1, 4, 3, C)
        comb = (pairs @ self._coefficients(self._g)) * self._scale  # (J-1, 4, 3, D)
        comb[:, 0::2, 0, :] += self._g  # value slots of the position row
        self._comb = np.ascontiguousarray(comb.reshape(-1, 4, 3 * n))
        self._amp = self._g_target - self._y0
        self._uin = self._input_table()
        self._rest = np.zeros((3, n))
        self._rest[0] = self._g  # the state at rest at the goal

    def _forcing_table(self):
        """Hermite pairs of ``f = sum_i w_i b_i(theta)`` (times K for ``pastor``): (J-1, 4, D)."""
        t = self._table
        v = t.values[:, :, : self.dmp.n_basis]  # (J, 4, N): e, z, dz, d2z per basis
        k, d = self._stiffness, self._damping
        u = v[:, 2] + k * v[:, 0] + d * v[:, 1]  # b_i at the nodes
        du = v[:, 3] + k * v[:, 1] + d * v[:, 2]  # db_i / dtheta
        w = self._stiffness * self._weights if self._pastor else self._weights
        uw, duw = u @ w, du @ w  # (J, D)
        return np.ascontiguousarray(np.stack([uw[:-1], duw[:-1], uw[1:], duw[1:]], axis=1))

    def _input_table(self):
        """Hermite pairs of the input ``u`` at the target goal: (J-1, 4, D).

        ``pastor``: ``K f - K (g* - y0) x``; ``ijspeert``: ``(g* - y0) f``; direct: ``f``.
        One interpolation then gives ``u`` on the feedback and goal-filter paths.
        """
        if self._pastor:
            x = self._phase_pairs
            return self._uw - (self._stiffness * x)[:, :, None] * self._amp
        if self._direct:
            return self._uw
        return self._uw * self._amp

    def _hermite(self, theta: float):
        i = bisect_right(self._nodes, theta) - 1
        if i >= self._n_int:
            i = self._n_int - 1
        h = self._steps_list[i]
        s = (theta - self._nodes[i]) / h
        s2 = s * s
        s3 = s2 * s
        return i, np.array(
            [1 - 3 * s2 + 2 * s3, (s - 2 * s2 + s3) * h, 3 * s2 - 2 * s3, (s3 - s2) * h]
        )

    def _forced(self, theta: float) -> np.ndarray:
        """Forced part of ``[y; yd; ydd]`` at ``theta <= theta_end`` (goal included in ``y``):
        (3, D). Past the table's end the runner treats the whole state as homogeneous."""
        i, w = self._hermite(theta)
        return (w @ self._comb[i]).reshape(3, self._n)

    def _forcing(self, theta: float, out: np.ndarray, gap=None, scale: float = 1.0) -> np.ndarray:
        """Input ``u`` of the transformation system at phase ``theta``, written into ``out`` (D,).

        At the target goal ``g*`` it is interpolated from :meth:`_input_table`; for the goal
        ``g = g* + scale * gap`` (the goal filter) ``pastor`` adds ``-K x (g - g*)`` and
        ``ijspeert`` adds ``(g - g*) f``, ``f = sum_i w_i b_i(theta)``.
        """
        if theta >= self._theta_end:
            out[:] = 0.0
            return out
        i, w = self._hermite(theta)
        np.dot(w, self._uin[i], out=out)
        shift = self._shift
        if gap is not None or shift is not None:
            # the amplitude differs from the table's by scale * gap + shift
            if gap is None:
                extra = shift
            else:
                extra = scale * gap if shift is None else scale * gap + shift
            if self._pastor:
                out -= (self._stiffness * math.exp(-self._alpha_x * theta)) * extra
            elif not self._direct:
                out += extra * (w @ self._uw[i])
        return out

    def _forcing_at(self, theta: float, g: np.ndarray) -> np.ndarray:
        """:meth:`_forcing` for the goal ``g``, as a new array."""
        gap = None if g is self._g_target else g - self._g_target
        return self._forcing(theta, np.empty(self._n), gap)

    def _reanchor(self, y, yd, start, goal):
        """Continue from position ``y`` and velocity ``yd`` with a new start and goal, at the
        current phase (used by runners on manifolds when their goal moves)."""
        n = self._n
        self._settle()  # sigma stays (input row 4)
        self._moving = None
        self._y0 = np.array(start, dtype=float).reshape(n)
        g = np.array(goal, dtype=float).reshape(n)
        self._g = g
        self._g_target = g
        self._amp = g - self._y0
        self._goal_gap = 0.0
        self._shift = None
        self._combine()
        u = self._forcing_at(self._theta, g)
        out = np.empty((3, n))
        out[0] = y
        out[1] = yd
        out[2] = (
            self._stiffness * (g - out[0]) - self._damping * self.duration * out[1] + u
        ) * self._inv_tau2
        self._out = out
        self._z = None
        self._hom = None

    def _reanchor_moving(self, y, yd, start, goal):
        """:meth:`_reanchor` without rebuilding the tables, for an anchor that moves every step
        (the goal filter of the manifold runners).

        The start only enters the input through the amplitude ``g - y0`` (``pastor``:
        ``u = K f - K (g - y0) x``; ``ijspeert``: ``u = (g - y0) f``), so the general step
        interpolates the input table of the amplitude the tables hold and adds the difference
        (``_shift``); the goal enters the general step as an input. The nominal path resumes
        after the next :meth:`_reanchor`. ``y, yd, start, goal``: float arrays (D,), owned by
        the runner from now on. Meant to be followed by a step (``state.ydd`` is stale until
        then).
        """
        self._settle()
        self._y0 = start
        old = self._shift
        self._g = self._g_target = goal
        self._goal_gap = 0.0
        shift = (goal - start) - self._amp
        self._shift = shift
        # the caller steps right away: the general step does not read the acceleration, which
        # keeps its last value here
        self._out = np.array((y, yd, self._out[2]))
        self._hom = None
        if (
            self._z is not None  # the last step was general: its inputs are current
            and self._pastor
            and not self._gap_row  # ... and its forcing held no goal-filter gap
            and self._theta < self._theta_end
        ):
            # the input rows take the new state, and the forcing at the current phase (the
            # last step's final one) only changes with the amplitude: u = K f - K (g - y0) x,
            # so u_new = u_old - K x (shift_new - shift_old), no table lookup
            inp = self._inp
            inp[0] = y
            np.multiply(yd, self.duration, out=inp[3])
            k_x = self._stiffness * math.exp(-self._alpha_x * self._theta)
            inp[6 + self._slot] -= k_x * (shift if old is None else shift - old)
            self._z = inp[3]
        else:  # the general step evaluates the forcing at the current phase itself
            self._z = None

    def _reanchor_moving_floats(self, y, yd, start, goal, goal_list=None):
        """:meth:`_reanchor_moving` for ``y, yd, start`` given as lists of floats (the rotation
        goal filters compute them in plain floats) and ``goal`` an array (D,) owned by the
        runner (``goal_list``: the same as a list, if the caller has it; passing the same array
        every step keeps its list).

        Nothing is written to the arrays: the state, the start and the shift of the amplitude
        are kept as lists until the step, which then takes :meth:`_step_moving_lists` (the general
        step without feedback, couplings or an inner goal filter, in plain floats and one
        small product) or, for any other step, first makes them arrays
        (:meth:`_settle_moving`, the same as :meth:`_reanchor_moving`). ``state`` is stale
        until the step.
        """
        if self._amp_of is not self._amp:
            self._amp_list = self._amp.tolist()
            self._amp_of = self._amp
        if goal_list is None:
            if self._goal_of is not goal:
                self._goal_list = goal.tolist()
                self._goal_of = goal
            goal_list = self._goal_list
        else:
            self._goal_list, self._goal_of = goal_list, goal
        self._g = self._g_target = goal
        self._goal_gap = 0.0
        shift = [(g - s) - a for g, s, a in zip(goal_list, start, self._amp_list, strict=True)]
        fb = self._fb
        if fb is not None:  # after a lean phase-stopping step: its lists take the new state
            # and the forcing at the current phase only changes with the amplitude
            old = fb[5] or self._zeros
            k_x = self._stiffness * math.exp(-self._alpha_x * self._theta)
            u = [v - k_x * (a - b) for v, a, b in zip(fb[4], shift, old, strict=True)]
            tau = self.duration
            self._fb = (y, [v * tau for v in yd], fb[2], fb[3], u, shift, start)
            return
        self._moving = (y, yd, start, shift, goal_list)
        self._hom = None
        self._z = None

    def _settle_moving(self):
        """The state :meth:`_reanchor_moving_floats` or :meth:`_step_moving_lists` left as lists,
        made arrays (what :meth:`_reanchor_moving` stores; the general step then evaluates the
        forcing at the current phase itself)."""
        y, yd, start, shift, _ = self._moving
        self._moving = None
        self._y0 = np.array(start)
        self._shift = np.array(shift)
        if y is not None:  # re-anchored, not stepped: the acceleration keeps its last value
            self._out = np.array((y, yd, self._out[2]))
        self._hom = None
        self._z = None

    def _step_moving_lists(self, dt):
        """:meth:`step` right after :meth:`_reanchor_moving_floats` without feedback (the
        runners on manifolds): ``(phase, [y, yd, ydd])``, lists of floats, or None when the
        step is not this lean one (the caller then calls :meth:`step`).

        The general step without feedback, couplings or a goal filter of this runner, for
        the ``pastor`` input before the table's end: ``[y, yd, ydd]`` after the step (3, D)
        are one ``(3, 5)`` matrix (the rows of the general step's free matrix for the inputs
        ``y, z = tau yd, u_k, u_k+1, g*``, the column of ``z`` times ``tau``) times those
        inputs; ``u = K f(theta) - K (g* - y0) x`` interpolated in plain floats from the same
        table (:meth:`_input_table`, the amplitude the tables hold) plus the shift
        ``-K x shift`` (:meth:`_forcing`). ``u_k`` at the phase of the last such step only
        changes with the amplitude, ``u_k = u_old - K x (shift - shift_old)``: kept from that
        step instead of looked up again.
        """
        moving = self._moving
        theta = self._theta
        h = self._h
        if (
            dt != self._dt
            or moving is None
            or moving[0] is None
            or self._couplings
            or self._lag is not None
            or not self._pastor
            or theta + h >= self._theta_end
        ):
            return None
        y, yd, start, shift, goal = moving
        uin = self._uin
        carry = self._u_carry
        if carry is not None and carry[0] is theta and carry[1] is uin:
            k_x = carry[2]
            u = [v - k_x * (a - b) for v, a, b in zip(carry[3], shift, carry[4], strict=True)]
        else:
            u = self._forcing_floats(
                theta, shift, self._stiffness * math.exp(-self._alpha_x * theta)
            )
        theta = theta + h
        phase = math.exp(-self._alpha_x * theta)
        k_x = self._stiffness * phase
        u_next = self._forcing_floats(theta, shift, k_x)
        out = self._moving_matrix.dot(np.array([*y, *yd, *u, *u_next, *goal]).reshape(self._shape5))
        self._u_carry = (theta, uin, k_x, u_next, shift)
        self._moving = (None, None, start, shift, goal)
        self._out = out
        self._theta = theta
        self.t += self._dt
        return phase, out.tolist()

    def _step_measured_lists(self, dt, y_meas, mode=0, gq=None, prev=None, low=0.0, high=0.0):
        """:meth:`step` with phase stopping in plain floats and one small product, for the
        runners on manifolds: ``y_meas`` the measured position (a list of D floats, finite),
        or None while the displacement sigma of an earlier pull is not yet forgotten. Returns
        ``(phase, [y, yd, ydd])`` as lists, or None when the step is not this lean one (the
        caller then calls :meth:`step`): without couplings or a goal filter of this runner,
        for the ``pastor`` input before the table's end. A state re-anchored by
        :meth:`_reanchor_moving_floats` (the manifold runners' goal filter) is taken as it is.

        With the C kernel (:mod:`dmpkit._rotation_kernel`) the arithmetic below is one call.
        ``mode`` 1 (quaternion) or 2 (pose) asks it for the rotation runners' work around the
        step as well (only with the kernel; None without it): ``y_meas`` is then the measured
        point (quaternion or pose, its quaternion to be unit within ``(low, high)``), mapped
        to tangent coordinates at the goal quaternion ``gq``, and the output map uses ``gq``
        and the last commanded quaternion ``prev``; returns the kernel's tuple (``phase`` at
        1, the point, quaternion, position, velocity and acceleration from 9 on), or None
        when the step or the measured point is not for this path (the caller's own path then
        validates the point).

        The general step's temporally coupled branch (:meth:`_step_general`, module notes):
        ``e - sigma = y_meas - (y + sigma)`` (``-sigma`` without a measurement) held over the
        step, ``s = 1 / (1 + alpha_px |e - sigma|^2)``, the step matrix ``sum_p s^p C_p``
        restricted to the inputs ``y, z, sigma, e - sigma, u_k, u_k+1, g*`` (6, 7) times
        them, the input ``u`` with the amplitude shift of a moving anchor. The state stays in
        lists (``u_k+1`` carried as the next ``u_k``) until a step of another kind, which
        first writes it to the input rows (:meth:`_settle_feedback`).
        """
        theta = self._theta
        h = self._h
        if (
            dt != self._dt
            or self._couplings
            or self._g is not self._g_target
            or not self._pastor
            or theta + h >= self._theta_end
            or (mode and _rk is None)
        ):
            return None
        fb = self._fb
        moving = self._moving
        if fb is not None:
            y, z, sig, ysig, u, shift, start = fb
        else:
            if moving is not None:
                y, yd, start, shift, _ = moving
                if y is None:
                    return None
                tau = self.duration
                z = [v * tau for v in yd]
                u = None
            else:
                shift = None if self._shift is None else self._shift.tolist()
                start = None
                if self._z is not None:  # after a general step: its input rows
                    inp = self._inp
                    y, z, u = inp[0].tolist(), inp[3].tolist(), inp[6 + self._slot].tolist()
                else:
                    out = self._out
                    y, z, u = out[0].tolist(), (out[1] * self.duration).tolist(), None
            if u is None:
                k_x = self._stiffness * math.exp(-self._alpha_x * theta)
                u = self._forcing_floats(theta, shift or self._zeros, k_x)
            if self._lag is None:
                sig = ysig = None
            else:
                sig, ysig = self._lag.tolist(), self._ysig.tolist()
        if _rk is not None:
            if y_meas is None and sig is None:
                return None  # nothing to stop the phase with
            g_t = self._g_target
            if self._goal_of is not g_t:
                self._goal_list = g_t.tolist()
                self._goal_of = g_t
            if self._kuin_of is not self._uin:
                self._kuin = memoryview(self._uin)
                self._kuin_of = self._uin
            res = _rk.measured(
                self._kctx,
                self._knodes,
                self._ksteps,
                self._kuin,
                y,
                z,
                sig,
                ysig,
                u,
                shift,
                y_meas,
                self._goal_list,
                theta,
                self.phase_stop_gain,
                self._kout_v,
                mode,
                gq,
                prev,
                low,
                high,
            )
            if res is None:  # a bad measurement: the caller's path (the general step) names it
                return None
            sig = res[6]
            self._fb = (res[2], res[5], sig, res[7], res[8], shift, start)
            self._moving = None
            self._lag = None if sig is None else True
            self._z = None
            self._hom = None
            self._out = self._kout
            self._theta = res[0]
            self.t += self._dt
            return res if mode else (res[1], [res[2], res[3], res[4]])
        if y_meas is not None:
            ref = y if sig is None else ysig
            err = [m - v for m, v in zip(y_meas, ref, strict=True)]
        elif sig is not None:
            err = [-v for v in sig]
        else:
            return None  # nothing to stop the phase with
        if sig is None:
            sig = self._zeros
        ee = 0.0
        for e in err:
            ee += e * e
        if not math.isfinite(ee):
            return None  # the general step names the bad measurement
        slow = 1.0 / (1.0 + self.phase_stop_gain * ee)
        theta = theta + slow * h
        s2 = slow * slow
        matrix = np.dot((1.0, slow, s2, s2 * slow), self._coupled7).reshape(6, 7)
        phase = math.exp(-self._alpha_x * theta)
        u_next = self._forcing_floats(theta, shift or self._zeros, self._stiffness * phase)
        g_t = self._g_target
        if self._goal_of is not g_t:
            self._goal_list = g_t.tolist()
            self._goal_of = g_t
        inputs = np.array([*y, *z, *sig, *err, *u, *u_next, *self._goal_list])
        full = matrix.dot(inputs.reshape(self._shape7))  # [y, yd, ydd, z, sigma, y + sigma]
        rows = full.tolist()
        sig = rows[4]
        if y_meas is None:  # forgotten once s is within 1e-9 of 1: the nominal path resumes
            ss = 0.0
            for v in sig:
                ss += v * v
            if self.phase_stop_gain * ss < 1e-9:
                sig = None
        self._fb = (rows[0], rows[3], sig, rows[5], u_next, shift, start)
        self._moving = None
        self._lag = None if sig is None else True  # sigma lives in the lists until settled
        self._z = None
        self._hom = None
        self._out = full[:3]
        self._theta = theta
        self.t += self._dt
        return phase, rows[:3]

    def _step_nominal_kernel(self, dt, mode, gq, prev):
        """The plain nominal step of :meth:`step` in one call of the C kernel
        (:mod:`dmpkit._rotation_kernel`; None without it, or when the step is not the plain
        nominal one: the caller then calls :meth:`step`), with the output map of a quaternion
        (``mode`` 1) or pose (2) runner at the goal quaternion ``gq``, ``prev`` the last
        commanded quaternion: ``(phase, point, q, p, yd, ydd)`` (lists; ``p`` None for
        quaternions). The same step as :meth:`step`'s: ``hom' = M3 hom``,
        ``[y; yd; ydd] = hom' +`` the Hermite interpolation of the combined table, its
        products as sums in a fixed order."""
        theta = self._theta + self._h
        if (
            _rk is None
            or dt != self._dt
            or theta > self._theta_end
            or self._hom is None
            or self._g is not self._g_target
            or self._couplings
        ):
            return None
        if self._kcomb_of is not self._comb:
            self._kcomb = memoryview(self._comb)
            self._kcomb_of = self._comb
        hom = self._hom
        res = _rk.nominal(
            self._km3,
            self._kcomb,
            self._knodes,
            self._ksteps,
            self._khom_v if hom is self._khom else hom,
            theta,
            self._alpha_x,
            self._khom_v,
            self._kout_v,
            mode,
            gq,
            prev,
        )
        self._hom = self._khom
        self._out = self._kout
        self._z = None
        self._theta = theta
        self.t += dt
        return res

    def _step_goal_kernel(
        self,
        dt,
        c,
        gap,
        tq,
        q_out,
        yd_out,
        start_q,
        p_out,
        start_p,
        ptarget,
        pgap,
        mode,
        goal,
        lean=0,
        meas=None,
        low=0.0,
        high=0.0,
    ):
        """A step of a quaternion (``mode`` 1) or pose (2) runner's goal filter in one call
        of the C kernel (:mod:`dmpkit._rotation_kernel`): what
        ``ManifoldRunner._move_rotation_goal`` (the goal at ``c`` times the first ``gap``
        from the target ``tq``; positions ``ptarget + c pgap``), :meth:`_reanchor_moving_floats`
        (the last output ``q_out, yd_out, p_out`` and the start ``start_q, start_p`` re-
        expressed at it) and then :meth:`_step_moving_lists` (``lean`` 0: no feedback) or
        :meth:`_step_measured_lists` (``lean`` 1: phase stopping with the measured point
        ``meas``, its quaternion unit within ``(low, high)``, or only sigma) do, the forcing
        at the current phase looked up in the table, and the output map. ``goal``: the
        tangent goal array (None: made from the kernel's list). Returns the kernel's tuple, or
        None without the kernel, for a measured point the kernel leaves to the caller's path,
        or when the step is not this lean one (the caller then takes those methods).
        """
        theta = self._theta
        if (
            _rk is None
            or dt != self._dt
            or self._couplings
            or (not lean and self._lag is not None)
            or not self._pastor
            or theta + self._h >= self._theta_end
        ):
            return None
        sig = ysig = None
        if lean:
            fb = self._fb
            if fb is not None:
                sig, ysig = fb[2], fb[3]
            elif self._lag is not None:
                sig, ysig = self._lag.tolist(), self._ysig.tolist()
            if meas is None and sig is None:
                return None  # nothing to stop the phase with
        if self._amp_of is not self._amp:
            self._amp_list = self._amp.tolist()
            self._amp_of = self._amp
        if self._kuin_of is not self._uin:
            self._kuin = memoryview(self._uin)
            self._kuin_of = self._uin
        res = _rk.goal(
            self._kctx,
            self._kmm,
            self._knodes,
            self._ksteps,
            self._kuin,
            c,
            gap,
            tq,
            q_out,
            yd_out,
            start_q,
            p_out,
            start_p,
            ptarget,
            pgap,
            self._amp_list,
            theta,
            self._kout_v,
            mode,
            lean,
            self.duration,
            meas,
            sig,
            ysig,
            self.phase_stop_gain,
            low,
            high,
        )
        if res is None:  # a bad measurement: the caller's path names it
            return None
        goal_list = res[4]
        if goal is None:
            goal = np.array(goal_list)
        self._g = self._g_target = goal
        self._goal_list, self._goal_of = goal_list, goal
        self._goal_gap = 0.0
        if lean:  # as _step_measured_lists leaves it
            sig = res[14]
            self._fb = (res[12], res[13], sig, res[15], res[16], res[6], res[5])
            self._moving = None
            self._lag = None if sig is None else True
        else:  # as _step_moving_lists leaves it
            self._fb = None
            self._moving = (None, None, res[5], res[6], goal_list)
        self._u_carry = None
        self._hom = None
        self._z = None
        self._out = self._kout
        self._theta = res[0]
        self.t += self._dt
        return res

    def _settle(self):
        """The lists of the lean steps (:meth:`_step_measured_lists`,
        :meth:`_reanchor_moving_floats`) written to the arrays the other steps read."""
        if self._fb is not None:
            self._settle_feedback()
        if self._moving is not None:
            self._settle_moving()

    def _settle_feedback(self):
        """The state :meth:`_step_measured_lists` left as lists, written to the input rows as
        the general step leaves it: ``y, z, sigma`` in rows 0, 3, 4, the forcing at the
        current phase in row ``6 + slot``, ``y + sigma`` as ``_ysig``, ``_lag`` (row 4, or
        None once sigma is forgotten), and the start and amplitude shift of a moving anchor."""
        y, z, sig, ysig, u, shift, start = self._fb
        self._fb = None
        inp = self._inp
        inp[0] = y
        inp[3] = z
        inp[6 + self._slot] = u
        self._err_row = True  # row 5 holds no error of the next step: zeroed or rewritten
        self._z = inp[3]
        if sig is None:
            inp[4] = 0.0
            self._lag = None
        else:
            inp[4] = sig
            self._lag = inp[4]
            self._ysig = np.array(ysig)
        if shift is not None:
            self._shift = np.array(shift)
        if start is not None:
            self._y0 = np.array(start)

    def _forcing_floats(self, theta, shift, k_x):
        """:meth:`_forcing` (``pastor``, ``theta`` inside the table) with the amplitude shifted
        by ``shift``, in plain floats: the Hermite interpolation of the input table minus
        ``K x shift`` (``k_x = K x(theta)``)."""
        nodes = self._nodes
        i = bisect_right(nodes, theta) - 1
        if i >= self._n_int:
            i = self._n_int - 1
        if self._uin_at != i or self._uin_of is not self._uin:
            self._uin_rows = self._uin[i].tolist()  # (4, D): one interval's Hermite pairs
            self._uin_of, self._uin_at = self._uin, i
        a, b, c, d = self._uin_rows
        h = self._steps_list[i]
        s = (theta - nodes[i]) / h
        s2 = s * s
        s3 = s2 * s
        w0, w1, w2, w3 = 1 - 3 * s2 + 2 * s3, (s - 2 * s2 + s3) * h, 3 * s2 - 2 * s3, (s3 - s2) * h
        return [
            w0 * p + w1 * q + w2 * r + w3 * t - k_x * e
            for p, q, r, t, e in zip(a, b, c, d, shift, strict=True)
        ]

    def _measured(self, y):
        """Validate a measured position; the common case (a float vector) costs ~0.5 us."""
        if type(y) is np.ndarray and y.shape == self._shape and y.dtype == np.float64:
            vals = y.tolist()
            if all(map(math.isfinite, vals)):
                return y
        return as_point(y, "y", self._n)

    def _couple(self, y_meas, measurements):
        """Sum of the couplings' acceleration terms and product of their phase rates."""
        out = self._out
        if measurements:
            check_measurements(self._reads, measurements)
        if y_meas is not None:
            measurements = dict(measurements, y=y_meas)
        ctx = Context(
            self.t,
            math.exp(-self._alpha_x * self._theta),
            out[0],
            out[1],
            None,
            self._g,
            self.duration,
            measurements,
        )
        acc = None
        rate = 1.0
        for c in self._couplings:
            a = c.acceleration(ctx)
            if a is not None:
                acc = a if acc is None else acc + a
            rate *= c.phase_rate(ctx)
        if acc is not None and not self._trusted:
            acc = np.asarray(acc, dtype=float)
            if acc.shape != self._shape or not np.all(np.isfinite(acc)):
                raise InvalidInputError(
                    f"coupling acceleration must be finite with shape {self._shape}, got {acc!r}"
                )
        if not (0.0 <= rate <= 1.0):
            raise InvalidInputError(f"coupling phase rates must lie in [0, 1], got {rate}")
        return acc, rate

    def _step_general(self, y_meas, measurements=None, coupled=None):
        """Exact step of ``[y - g*, z, g - g*]`` with FOH forcing; goal filter, phase stop."""
        if coupled is not None:
            acc, rate = coupled
        elif self._couplings:
            acc, rate = self._couple(y_meas, measurements or {})
        else:
            acc, rate = None, 1.0
        g_t = self._g_target
        inp = self._inp
        if self._inp_goal is not g_t:
            inp[8] = g_t
            self._inp_goal = g_t
        slot = self._slot
        # after a general step or a re-anchoring input row 0 holds the position
        y = self._out[0] if self._z is None else inp[0]
        if self._z is None:  # the previous step was not general: z = tau * yd, u not current
            inp[0] = y
            np.multiply(self._out[1], self.duration, out=inp[3])
            gap = None if self._g is g_t else self._g - g_t
            self._forcing(self._theta, inp[6 + slot], gap)
        filtering = self._g is not g_t
        if filtering:
            if not self._gap_row:  # the filter starts (or has a new target): row = g - g*
                np.subtract(self._g, g_t, out=inp[10])
                self._gap_row = True
        elif self._gap_row:
            inp[10] = 0.0
            self._gap_row = False
        theta = self._theta
        decay = self._goal_decay
        lag = self._lag  # sigma (input row 4) while it is not zero, else None
        coupled = y_meas is not None or lag is not None
        if coupled:  # temporal coupling (module notes)
            err = inp[5]  # e - sigma, held over the step
            if y_meas is not None:
                np.subtract(y_meas, y if lag is None else self._ysig, out=err)
            else:  # no measurement: no error, but sigma still slows it down
                np.negative(lag, out=err)
            self._err_row = True
            slow = 1.0 / (1.0 + self.phase_stop_gain * float(err @ err))
            theta += rate * slow * self._h
            pw = self._powers
            pw[1] = slow
            pw[2] = slow * slow
            pw[3] = pw[2] * slow
            np.dot(pw, self._coupled[slot], out=self._mbuf)
            matrix = self._mview
            decay = 1.0 + slow * (decay - 1.0)
        else:
            if self._err_row:
                inp[5] = 0.0
                self._err_row = False
            theta += rate * self._h
            matrix = self._general[slot]
        # the forcing at the end of the step, written in place; with the goal filter the goal
        # has moved to g* + decay (g - g*) by then
        if filtering:
            self._forcing(theta, inp[7 - slot], inp[10], decay)
        else:
            self._forcing(theta, inp[7 - slot])
        if acc is not None:  # held over the step (zero-order hold)
            inp[9] = acc
            self._acc_row = True
        elif self._acc_row:
            inp[9] = 0.0
            self._acc_row = False
        full = matrix @ inp  # (6, D) = [y, yd, ydd, z, sigma, y + sigma]
        inp[:5] = full[:5]  # the next step's state rows (yd and ydd rows are not used)
        out = full[:3]
        if coupled:  # sigma' = -alpha_py e - lambda sigma, e held over the step
            self._ysig = full[5]
            if y_meas is not None:
                self._lag = inp[4]
            elif self.phase_stop_gain * float(inp[4] @ inp[4]) < 1e-9:
                inp[4] = 0.0
                self._lag = None  # forgotten (s within 1e-9 of 1): the nominal path resumes
        self._z = inp[3]
        self._slot = 1 - slot
        if filtering:
            self._goal_gap *= decay  # max |g - g*| shrinks by exactly this factor
            if self._goal_gap <= self._tol:
                self._g = g_t  # converged: back to the nominal path with the new goal
                self._combine()
            else:  # g - g* decays by exactly this factor; g lives in its own buffer
                inp[10] *= decay
                np.add(g_t, inp[10], out=self._g_buffer)
                self._g = self._g_buffer
        self._out = out
        self._theta = theta
        self.t += self._dt
        self._hom = None  # recomputed by the next nominal step
        return State(self.t, math.exp(-self._alpha_x * theta), out[0], out[1], out[2])

    def __getstate__(self) -> dict:
        """Pickling and copying: the C kernel's memoryviews (which pickle refuses) as the
        arrays they view; :meth:`__setstate__` views them again."""
        return {k: v.obj if type(v) is memoryview else v for k, v in self.__dict__.items()}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        for key in _KERNEL_VIEWS:
            value = state.get(key)
            if value is not None:
                setattr(self, key, memoryview(value))

    def __repr__(self) -> str:
        return f"Runner(t={self.t:.4g}, phase={self.phase:.4g}, n_dims={self._n})"


# the Runner's attributes that hold memoryviews for the C kernel
_KERNEL_VIEWS = (
    "_knodes",
    "_ksteps",
    "_kctx",
    "_km3",
    "_kmm",
    "_kuin",
    "_kcomb",
    "_kout_v",
    "_khom_v",
)
