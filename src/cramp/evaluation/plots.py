"""PNG plots of a suite: success rate and makespan against the number of agents, one line per
(obstacle density, planner), one panel per map size (Paper Fig. 5 style)."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never open a window (headless machines, worker processes)
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["PlotPoint", "plot_against_agents"]

# (planner, size, density, agents) -> aggregate summary
PlotPoint = tuple[str, int, float, int]

_PLOTTED = (
    ("success_rate", "success rate (%)"),
    ("makespan_success", "makespan (successful episodes)"),
)


def plot_against_agents(
    summaries: Mapping[PlotPoint, Mapping[str, Any]],
    path_prefix: str | os.PathLike[str],
    *,
    paper_lines: Mapping[tuple[str, float], Sequence[tuple[int, float | None]]] | None = None,
    title: str = "",
) -> list[str]:
    """Write ``<prefix>_success_rate.png`` and ``<prefix>_makespan.png``; return their paths.

    ``paper_lines`` adds dashed reference lines: ``{(label, density): [(agents, value), ...]}``
    for the success-rate plot and ``{(label + ":makespan", density): ...}`` for the makespan
    plot (values None are skipped).
    """
    sizes = sorted({size for _, size, _, _ in summaries})
    if not sizes:
        raise ValueError("plot_against_agents: nothing to plot")
    planners = list(dict.fromkeys(p for p, _, _, _ in summaries))
    densities = sorted({d for _, _, d, _ in summaries})
    colours = plt.get_cmap("viridis")
    styles = ["-o", "-s", "-^", "-D", "-v", "-x"]
    written = []
    for metric, label in _PLOTTED:
        fig, axes = plt.subplots(1, len(sizes), figsize=(5.5 * len(sizes), 4), squeeze=False)
        for ax, size in zip(axes[0], sizes, strict=True):
            for d_index, density in enumerate(densities):
                colour = colours(d_index / max(1, len(densities) - 1) * 0.85)
                for p_index, planner in enumerate(planners):
                    points = sorted(
                        (agents, s[metric]) for (p, sz, d, agents), s in summaries.items()
                        if p == planner and sz == size and d == density
                    )
                    points = [(a, v) for a, v in points if not math.isnan(v)]
                    if not points:
                        continue
                    xs, ys = zip(*points, strict=True)
                    ax.plot(xs, ys, styles[p_index % len(styles)], color=colour,
                            label=f"{planner}, d={density:g}")
                for (name, d), line in (paper_lines or {}).items():
                    is_makespan = name.endswith(":makespan")
                    if d != density or is_makespan != (metric == "makespan_success"):
                        continue
                    pts = [(a, v) for a, v in line if v is not None]
                    if pts:
                        xs, ys = zip(*pts, strict=True)
                        ax.plot(xs, ys, "--", color=colour, alpha=0.6,
                                label=f"{name.removesuffix(':makespan')} (paper), d={density:g}")
            ax.set_xscale("log", base=2)
            agents_seen = sorted({a for (_, sz, _, a) in summaries if sz == size})
            ax.set_xticks(agents_seen, [str(a) for a in agents_seen])
            ax.set_xlabel("agents")
            ax.set_ylabel(label)
            ax.set_title(f"{title} {size}x{size}".strip())
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        suffix = "success_rate" if metric == "success_rate" else "makespan"
        out = f"{os.fspath(path_prefix)}_{suffix}.png"
        fig.savefig(out, dpi=110)
        plt.close(fig)
        written.append(out)
    return written
