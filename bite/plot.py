"""A picture of a run: each robot's path, and where the formation switched (needs matplotlib)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .spec import Team
from .team import TeamReport

__all__ = ["plot_run"]

_COLORS = {"pink": "#e377c2", "blue": "#1f77b4", "yellow": "#bcbd22", "red": "#d62728", "green": "#2ca02c"}


def plot_run(report: TeamReport, team: Team, path: str) -> None:
    """Write the robots' paths (ground truth) and the formation switches to a PNG at ``path``."""
    if report.world is None:
        raise ValueError("this run kept no world to plot")
    fig, ax = plt.subplots(figsize=(10, 4))
    attrs = team.attributes()
    for robot in team.robots:
        body = report.world.bodies.get(robot)
        if body is None or not body.path:
            continue
        xs, ys = zip(*body.path, strict=True)
        color = _COLORS.get(str(attrs.get(robot, {}).get("color", "")), None)
        ax.plot(xs, ys, label=f"{robot} ({report.distance(robot) / 1000:.2f} m)", color=color, linewidth=1.5)
        ax.plot(xs[-1], ys[-1], "o", color=color)
    for i, (_, _robot, (x, y)) in enumerate(report.switches):
        ax.plot(x, y, "kx", markersize=8, label="formation switch" if i == 0 else None)
    ax.set_xlabel("x (mm): the course")
    ax.set_ylabel("y (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    title = f"{team.spec.mission}, configuration {report.configuration}: task time {report.robot_task_s:.1f} s"
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
