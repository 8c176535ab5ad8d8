"""The learning curve of a policy search (matplotlib, imported lazily)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_learning_curve"]


def plot_learning_curve(result, path=None, ax=None, label=None, *, overwrite=False):
    """Cost against update: the mean's cost (line) over the samples' costs (grey dots).

    Parameters
    ----------
    result : SearchResult
    path : str or Path, optional
        Write the figure there (PNG, SVG, ... by the suffix).
    ax : matplotlib Axes, optional
        Draw into it (several searches on one axis); a new figure otherwise.
    label : str, optional
        Legend label (default: the method's name).
    overwrite : bool, default False
        Replace an existing file at ``path``; without it an existing file is refused before
        anything is drawn.

    Returns
    -------
    matplotlib Axes
    """
    from pathlib import Path

    from ..errors import InvalidInputError
    from ..plotting import require_matplotlib, save_figure

    if path is not None:
        target = Path(path)
        if target.is_dir():
            raise InvalidInputError(f"path {str(target)!r} is a folder, not a figure file")
        if target.exists() and not overwrite:
            raise InvalidInputError(
                f"path {str(target)!r} exists; pass overwrite=True to replace it"
            )
    plt = require_matplotlib()
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.0, 3.4))
    costs = np.asarray(result.costs)
    updates = np.arange(costs.shape[0])
    label = label or type(result.optimizer).__name__
    if costs.size:
        ax.plot(np.repeat(updates, costs.shape[1]), costs.ravel(), ".", color="0.75", ms=2)
    curve = np.asarray(result.mean_costs)
    if curve.size == 0 or np.all(np.isnan(curve)):
        curve = costs.min(axis=1) if costs.size else curve
    line = ax.plot(updates, curve, lw=1.5, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("update")
    ax.set_ylabel("cost")
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)
    if fig is not None and path is not None:
        save_figure(plt, fig, path)
    elif path is not None:
        ax.figure.savefig(path)
    return line[0].axes
