"""Figures with matplotlib (an optional dependency, imported lazily)."""

from __future__ import annotations

__all__ = ["require_matplotlib", "plot_paths", "plot_profiles", "save_figure"]


def require_matplotlib():
    """Import matplotlib with the non-interactive Agg backend, or explain how to install it."""
    try:
        import matplotlib
    except ImportError:
        raise ImportError("plotting needs matplotlib: pip install 'dmpkit[plot]'") from None
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_figure(plt, fig, path, dpi: int = 110) -> None:
    """Lay out, write and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def plot_paths(ax, demos, rollouts, *, title=None, goals=None):
    """2-D paths: demonstrations (grey) and rollouts (coloured) on one axis."""
    for d in demos:
        ax.plot(d.y[:, 0], d.y[:, 1], color="0.6", lw=2.5, zorder=1)
    for r in rollouts:
        ax.plot(r.y[:, 0], r.y[:, 1], lw=1.2, zorder=2)
    if goals is not None:
        for g in goals:
            ax.plot(g[0], g[1], "k*", ms=8, zorder=3)
    if title:
        ax.set_title(title, fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.tick_params(labelsize=7)


def plot_profiles(axes, trajectories, labels):
    """Position, velocity and acceleration of the first dimension against time."""
    for traj, label in zip(trajectories, labels, strict=True):
        for ax, data in zip(axes, (traj.y, traj.yd, traj.ydd), strict=True):
            ax.plot(traj.t, data[:, 0], label=label)
    for ax, name in zip(axes, ("y", "yd", "ydd"), strict=True):
        ax.set_ylabel(name)
    axes[-1].set_xlabel("t [s]")
    axes[0].legend(fontsize=7)
