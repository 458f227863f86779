"""The Pareto figure of a campaign: every evaluation's worst-family max tracking error against
its worst-family max sync error [mm], the front, the best point and the config's own gains."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from arcsync_core.tuning import pareto_front


def write_pareto(evaluations: list[dict[str, Any]], best_index: int, baseline_index: int | None, path: Path) -> Path:
    """Draw ``evaluations`` (each with ``index``, ``tracking_mm``, ``sync_mm``) into ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")  # no display: the CLI, the service's worker and the tests alike
    import matplotlib.pyplot as plt

    index = np.array([e["index"] for e in evaluations])
    t = np.array([e["tracking_mm"] for e in evaluations], dtype=np.float64)
    s = np.array([e["sync_mm"] for e in evaluations], dtype=np.float64)
    front = pareto_front(t, s)
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=100)
    try:
        ok = np.isfinite(t) & np.isfinite(s)
        ax.scatter(1e3 * t[ok], 1e3 * s[ok], s=10, c=index[ok], cmap="viridis", label="evaluations (colour: index)")
        if front.size:
            ax.plot(1e3 * t[front], 1e3 * s[front], "-o", color="tab:red", ms=4, label="Pareto front")
        for which, marker, label in ((baseline_index, "s", "config's gains"), (best_index, "*", "best")):
            hit = np.flatnonzero(index == which)
            if which is not None and hit.size and ok[hit[0]]:
                i = hit[0]
                ax.plot(1e3 * t[i], 1e3 * s[i], marker, color="black", ms=12, mfc="none", label=label)
        ax.set_xlabel("max tracking error, worst family [µm]")
        ax.set_ylabel("max sync error, worst family [µm]")
        ax.set_title(f"{len(evaluations)} evaluations")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, format="png")
    finally:
        plt.close(fig)
    return path
