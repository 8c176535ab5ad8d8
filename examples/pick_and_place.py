"""A pick-and-place task as five primitives joined with the blended carry-over scheme.

Run: python examples/pick_and_place.py
"""

import numpy as np

from dmpkit.sequence import pick_and_place

for scheme in ("carry", "rest"):
    task = pick_and_place([0.4, 0.2, 0.05], [0.1, -0.3, 0.1], scheme=scheme)
    traj, junctions = task.rollout(0.002, return_junctions=True)
    print(f"{scheme}: {traj.duration:.2f} s, junction samples {junctions}")
    for seg, j in zip(task.segments, junctions, strict=False):
        print(f"  {seg.name:8s} ends {np.linalg.norm(traj.y[j - 1] - seg.goal):.1e} from its goal")
