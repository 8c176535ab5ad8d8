"""Policy improvement on dmpbbo's via-point task with PoWER, PI-BB and CMA-ES.

Run: python examples/policy_via_point.py [figure.png]
The rollouts of one update come from one matrix product (a batched cost). For rollouts that
are simulations, pass a per-vector cost and an executor, e.g.
``optimize(search, cost, 100, executor=ProcessPoolExecutor())`` or, on a dask cluster,
``executor=distributed.Client("scheduler:8786").get_executor()``.
"""

import sys

from dmpkit.learning import CMAES, PIBB, PoWER, ViaPoint, optimize

task = ViaPoint()  # start (0, 0), goal (1, 1), via-point (0.4, 0.7) at 30 % of the duration
searches = {
    "PoWER": PoWER(task.initial, sigma=1.0, n_samples=10, decay=0.9, seed=1),
    "PI-BB": PIBB(task.initial, sigma=1.0, n_samples=10, decay=0.9, seed=1),
    "CMA-ES": CMAES(task.initial, 1.0, 10, decay=0.9, seed=1, mu=2),  # numpy backend
}
try:
    searches["CMA-ES (cma)"] = CMAES(task.initial, 1.0, 10, decay=0.9, seed=1, mu=2, backend="cma")
except ImportError as exc:  # the learning extra is not installed
    print(exc)

print(f"via-point distance before: {task.distance(task.initial):.3f}")
results = {}
for name, search in searches.items():
    results[name] = optimize(search, task.costs, 100, batched=True)
    print(f"{name:12s} after 100 updates: {task.distance(results[name].mean):.1e}")

figure = next((a for a in sys.argv[1:] if a.endswith((".png", ".svg", ".pdf"))), None)
if figure:
    from dmpkit.learning import plot_learning_curve
    from dmpkit.plotting import require_matplotlib, save_figure

    plt = require_matplotlib()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for name, result in results.items():
        plot_learning_curve(result, ax=ax, label=name)
    save_figure(plt, fig, figure)
    print("wrote", figure)
