"""The learning curve of a policy search (matplotlib, imported lazily)."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_learning_curve"]


def plot_learning_curve(result, path=None, ax=None, label=None, *, overwrite=False):
    """Cost against the number of updates done: the mean's cost (line) over the samples'
    costs (grey dots).

    At ``x = u`` (integer ticks) the line shows the cost of the mean after ``u`` updates,
    from the initial mean (``u = 0``) to the final one (``u = U``,
    :attr:`~dmpkit.learning.SearchResult.mean_curve`), and the dots the costs of the samples
    drawn around that mean (update ``u``'s). A search run with ``evaluate_mean=False`` draws
    the best sample of each update instead (update ``u``'s at ``x = u``, the ``update u`` of
    :func:`~dmpkit.learning.optimize`'s progress line), and says so in the legend.

    Parameters
    ----------
    result : SearchResult
    path : str or Path, optional
        Write the figure there (PNG, SVG, ... by the suffix).
    ax : matplotlib Axes, optional
        Draw into it (several searches on one axis); a new figure otherwise.
    label : str, optional
        Legend label (default: the method's name), followed by what the line shows.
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
    from matplotlib.ticker import MaxNLocator

    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.0, 3.4))
    costs = np.asarray(result.costs)  # (U, K)
    label = label or type(result.optimizer).__name__
    if costs.size:
        updates = np.arange(costs.shape[0])
        ax.plot(np.repeat(updates, costs.shape[1]), costs.ravel(), ".", color="0.75", ms=2)
    mean_costs = np.asarray(result.mean_costs)
    if mean_costs.size and not np.all(np.isnan(mean_costs)):
        final = getattr(result, "final_mean_cost", float("nan"))
        curve = np.append(mean_costs, final) if np.isfinite(final) else mean_costs
        what = "mean"
    else:  # the mean was not evaluated: the best sample of each update
        curve = costs.min(axis=1) if costs.size else mean_costs
        what = "best sample"
    line = ax.plot(np.arange(curve.size), curve, lw=1.5, label=f"{label}: {what}")
    ax.set_yscale("log")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("updates done")
    ax.set_ylabel("cost (dots: samples)")
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)
    if fig is not None and path is not None:
        save_figure(plt, fig, path)
    elif path is not None:
        ax.figure.savefig(path)
    return line[0].axes
