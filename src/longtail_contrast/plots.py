"""Plots of what the components record (matplotlib, imported only when a plot is drawn)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["plot_stability"]


def plot_stability(
    epochs: Sequence[int], aris: Sequence[float], *, ax: Any = None, label: str | None = None
) -> Any:
    """EFC's pseudo-label stability, the paper's Fig. 7: the ARI of each re-clustering with the
    previous one against its epoch.

    For an `EvolvingFeatureClustering` ``efc``:
    ``plot_stability(efc.cluster_epochs[1:].tolist(), efc.stability)`` (the first clustering
    has no predecessor).

    Parameters
    ----------
    epochs : Sequence[int]
        The epochs of the re-clusterings.
    aris : Sequence[float]
        Their ARIs, one per epoch.
    ax : matplotlib.axes.Axes, optional
        Where to draw; a new figure when omitted.
    label : str, optional
        The line's legend entry (several runs in one axes).

    Returns
    -------
    matplotlib.axes.Axes
    """
    if len(epochs) != len(aris):
        raise ValueError(f"epochs and aris must be as long, got {len(epochs)} and {len(aris)}")
    if ax is None:  # an axes given needs no pyplot (e.g. a report's Agg figure)
        try:
            import matplotlib.pyplot as plt
        except ImportError as error:  # pragma: no cover - depends on the environment
            raise ImportError("plot_stability needs matplotlib: pip install matplotlib") from error
        _, ax = plt.subplots(figsize=(5, 3))
    ax.plot(list(epochs), list(aris), marker="o", label=label)
    ax.set_xlabel("epoch")
    ax.set_ylabel("ARI with the previous clustering")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("EFC pseudo-label stability")
    ax.grid(alpha=0.3)
    return ax
