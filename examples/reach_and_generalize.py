"""Learn a 3-D reach from one demonstration and run it towards new goals, slower, online.

Run: python examples/reach_and_generalize.py
"""

import numpy as np

import dmpkit as dk

t = np.linspace(0.0, 1.5, 750)  # (T,)
s = t / t[-1]
shape = 10 * s**3 - 15 * s**4 + 6 * s**5
y = np.outer(shape, [0.4, 0.1, -0.2]) + 0.05 * np.sin(np.pi * s)[:, None]  # (T, 3)
demo = dk.Trajectory(t, y)

dmp = dk.DMP(n_basis=50).fit(demo)
rep = dmp.rollout()
print("reproduction error / extent:", np.abs(rep.y - y).max() / demo.extent)

goals = dmp.goal + np.array([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]])
batch = dmp.rollout(goal=goals, duration=3.0, end_time=9.0)  # y: (3, T, 3)
print("final errors:", np.linalg.norm(batch.y[:, -1] - goals, axis=1))

run = dmp.runner()
for k in range(6000):
    if k == 500:
        run.goal = dmp.goal + np.array([0.0, 0.2, 0.0])  # online goal change
    state = run.step(0.001)
print("runner done:", run.done, "at", state.y)
