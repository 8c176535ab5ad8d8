"""dmpkit: Dynamic Movement Primitives learned from demonstration.

Quick start::

    import dmpkit as dk
    demo = dk.Trajectory(t, y)
    dmp = dk.DMP(n_basis=50).fit(demo)
    out = dmp.rollout(goal=new_goal, duration=2.0, dt=0.002)
"""

from .dmp import DMP
from .errors import DmpkitError, DmpkitWarning, InvalidInputError, ModelFormatError
from .io import load, save
from .runner import Runner, State
from .trajectory import Trajectory

__version__ = "0.1.0"

__all__ = [
    "DMP",
    "Trajectory",
    "Runner",
    "State",
    "load",
    "save",
    "DmpkitError",
    "InvalidInputError",
    "ModelFormatError",
    "DmpkitWarning",
    "__version__",
]
