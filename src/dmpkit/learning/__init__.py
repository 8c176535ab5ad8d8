"""Policy improvement of DMPs (PoWER, PI-BB, CMA-ES) and learning from the statistics of
several demonstrations (GMR, weight distributions, variable stiffness, HSMM weighting).

``scikit-learn`` (for :class:`GMR`'s EM) also comes with the ``learning`` extra and is imported
only when a mixture is fitted.

:class:`CMAES` runs dmpkit's own numpy CMA-ES by default; ``cma`` (for
``CMAES(backend="cma")``) comes with the ``learning`` extra (``pip install
'dmpkit[learning]'``) and is imported only when such a search is built; a cluster needs the
``cluster`` extra (``dask[distributed]``), used only through the Executor you pass.

Example
-------
>>> from dmpkit.learning import PIBB, ViaPoint, optimize
>>> task = ViaPoint()
>>> search = PIBB(task.initial, sigma=1.0, n_samples=10, decay=0.9, seed=1)
>>> result = optimize(search, task.costs, 100, batched=True)
>>> task.distance(result.mean) < 1e-3
True
"""

# importing GMR, WeightDistribution, StiffnessProfile and HSMM registers their model formats, so
# dmpkit.load reads them once dmpkit.learning is imported
from .distributions import WeightDistribution
from .gmr import GMR, align_in_phase
from .hsmm import HSMM, reproduce
from .optimizers import CMAES, PIBB, Optimizer, PoWER, load_optimizer, optimizer_from_state
from .plot import plot_learning_curve
from .search import EvaluationError, Retry, SearchResult, evaluate, optimize
from .stiffness import StiffnessProfile, StiffnessRunner, stiffness_along
from .tasks import DMPSearchSpace, ViaPoint

__all__ = [
    "Optimizer",
    "PoWER",
    "PIBB",
    "CMAES",
    "optimize",
    "evaluate",
    "SearchResult",
    "Retry",
    "EvaluationError",
    "optimizer_from_state",
    "load_optimizer",
    "plot_learning_curve",
    "ViaPoint",
    "DMPSearchSpace",
    "GMR",
    "align_in_phase",
    "WeightDistribution",
    "StiffnessProfile",
    "StiffnessRunner",
    "stiffness_along",
    "HSMM",
    "reproduce",
]
