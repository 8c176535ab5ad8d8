"""A pose (position + quaternion) DMP generalized to a new goal pose.

Run: python examples/orientation.py
"""

import numpy as np

import dmpkit as dk
from dmpkit.spaces import quat_exp, quat_multiply

t = np.linspace(0.0, 2.0, 1000)
s = t / t[-1]
shape = 10 * s**3 - 15 * s**4 + 6 * s**5
q = quat_multiply(quat_exp(np.outer(shape, [0.5, 1.0, -1.2])), quat_exp([0.1, 0.2, 0.3]))
p = np.outer(shape, [0.3, -0.2, 0.4])
pose = np.concatenate([p, q], axis=1)  # (T, 7): x, y, z, qw, qx, qy, qz

dmp = dk.DMP(50, space=dk.Pose()).fit((t, pose))
goal = pose[-1].copy()
goal[:3] += [0.1, 0.1, 0.0]
goal[3:] = quat_multiply(quat_exp([0.0, 0.0, 1.0]), goal[3:])
out = dmp.rollout(goal=goal, end_time=3 * dmp.duration)
angle = dk.UnitQuaternion().distance(out.quaternions[-1], goal[3:])
print("final position error:", np.linalg.norm(out.positions[-1] - goal[:3]), "angle:", angle)
print("angular velocity at t = 1 s:", out.angular_velocity[np.searchsorted(out.t, 1.0)])
