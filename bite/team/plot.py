"""A picture of a run: each robot's path, and where the formation switched (needs matplotlib)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.backend_bases import FigureCanvasBase

from ..spec import Team
from .runner import TeamReport

__all__ = ["FORMATS", "plot_file", "plot_run"]

FORMATS = tuple(sorted(FigureCanvasBase.get_supported_filetypes()))  # what savefig writes, by suffix

_COLORS = {"pink": "#e377c2", "blue": "#1f77b4", "yellow": "#bcbd22", "red": "#d62728", "green": "#2ca02c"}


def plot_file(path: str) -> tuple[str, str]:
    """The file a picture asked for as ``path`` is written to (a PNG when it has no suffix), and
    why it cannot be ("" when it can)."""
    suffix = Path(path).suffix.lower().lstrip(".")
    if Path(path).is_dir():
        return path, ""  # refused as a folder where outputs are checked
    if not suffix:
        return f"{path}.png", ""
    if suffix not in FORMATS:
        return path, f"a picture is written as one of {', '.join('.' + f for f in FORMATS)}, not .{suffix}"
    return path, ""


def plot_run(report: TeamReport, team: Team, path: str, title: str | None = None) -> None:
    """Write the robots' paths (ground truth) and the formation switches to a PNG at ``path``
    (``title``: instead of the mission, configuration and task time, e.g. for a stopped run)."""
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
    ax.set_title(
        title or f"{team.spec.mission}, configuration {report.configuration}: task time {report.robot_task_s:.1f} s"
    )
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
