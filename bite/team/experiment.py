"""The paper's experiment (§IV-A): every configuration, several runs, one row per run.

Each run is a whole team through :func:`bite.team.runner.run_team`: simulated AIBOs through the real
Tekkotsu adapter, real Zenoh through an embedded router, with perception noise seeded by the run
number so runs differ. Times are in robot seconds (the world runs ``speed`` times faster); the
interaction split is the team's mean per robot.

With a :class:`~bite.chaos.linkprofile.LinkProfile` (``bite experiment --link wifi-80211b``) every
robot reaches the router through its own :class:`~bite.chaos.proxy.LinkProxy` shaped by that
profile, standing in for the paper's wireless network.
"""

from __future__ import annotations

import asyncio
import csv
import statistics
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from ..bus.session import free_port
from ..chaos.linkprofile import LinkProfile
from ..chaos.proxy import LinkProxy
from ..errors import ConfigError
from ..robots.aibo import FleetConfig
from ..spec import Team, load_team
from .runner import TeamReport, run_team, team_config

__all__ = [
    "COLUMNS",
    "CsvLog",
    "RunRow",
    "experiment_figure",
    "plot_experiment",
    "run_experiment",
    "runs_label",
    "selected_configurations",
    "summary_table",
    "write_csv",
]


@dataclass(frozen=True)
class RunRow:
    """One run of one configuration."""

    configuration: str
    run: int
    seed: int
    task_s: float
    interaction_s: float
    synchronization_s: float  # decide points
    allocation_s: float
    termination_s: float
    messages: int
    bytes: int
    formation_error_mm: float
    success: bool


COLUMNS = [f.name for f in fields(RunRow)]


async def run_experiment(
    spec: str,
    configurations: Sequence[str],
    runs: int,
    *,
    speed: float = 5.0,
    noise: tuple[float, float] = (0.03, 0.01),
    progress: Callable[[str, int], None] | None = None,
    link: LinkProfile | None = None,
    on_row: Callable[[RunRow], None] | None = None,
) -> list[RunRow]:
    """Run every configuration ``runs`` times; ``on_row(row)`` then ``progress(configuration, run)``
    after each (write the row there, as :class:`CsvLog` does, and an interrupted experiment keeps
    the runs it finished).

    ``link`` shapes every robot's link to the router (None: agents connect to it directly).
    """
    rows = []
    for name in configurations:
        team = load_team(spec, name)
        for k in range(runs):
            fleet = FleetConfig(noise=noise, seed=k)
            report = await _run_linked(team, speed, fleet, link, k) if link else await _run_team(team, speed, fleet)
            s = speed  # interaction times are wall clock inside the run: express them in robot time
            decide, alloc, term = (report.mean(f) * s for f in ("decide_s", "allocate_s", "terminate_s"))
            fe = report.extra("formation_error.mean")
            rows.append(
                RunRow(
                    configuration=name,
                    run=k + 1,
                    seed=k,
                    task_s=round(report.robot_task_s, 3),
                    interaction_s=round(decide + alloc + term, 4),
                    synchronization_s=round(decide, 4),
                    allocation_s=round(alloc, 4),
                    termination_s=round(term, 4),
                    messages=int(report.total("messages")),
                    bytes=int(report.total("bytes")),
                    formation_error_mm=round(fe, 1) if fe is not None else float("nan"),
                    success=report.ok,
                )
            )
            if on_row is not None:
                on_row(rows[-1])
            if progress is not None:
                progress(name, k + 1)
    return rows


async def _run_team(team: Team, speed: float, fleet: FleetConfig) -> TeamReport:
    return await run_team(team, team_config(team, speed=speed), fleet=fleet)


async def _run_linked(team: Team, speed: float, fleet: FleetConfig, link: LinkProfile, seed: int) -> TeamReport:
    """One run with every robot behind its own proxy shaped by ``link``, in front of the router."""
    port = free_port()
    proxies = {r: LinkProxy(r, ("127.0.0.1", port), link, seed=seed * 100 + i) for i, r in enumerate(team.robots)}
    async with asyncio.TaskGroup() as tg:
        relays = [tg.create_task(p.serve(), name=f"link:{r}") for r, p in proxies.items()]
        try:
            return await run_team(
                team,
                team_config(team, speed=speed),
                listen=(f"tcp/127.0.0.1:{port}",),
                fleet=fleet,
                connect={r: (p.endpoint,) for r, p in proxies.items()},
            )
        finally:
            for t in relays:
                t.cancel()
    raise AssertionError("unreachable")  # pragma: no cover


def selected_configurations(team: Team, configs: str | None) -> list[str]:
    """The configurations ``--configs`` names (comma separated; None: every one the spec declares);
    :class:`~bite.errors.ConfigError` naming the unknown ones, or when there are none."""
    names = [c for c in (configs.split(",") if configs else team.spec.configurations) if c]
    unknown = [c for c in names if c not in team.spec.configurations]
    if unknown or not names:
        raise ConfigError(
            f"unknown configuration(s) {', '.join(unknown) or '(none given)'}; the spec has "
            f"{', '.join(team.spec.configurations) or 'none'}"
        )
    return names


def write_csv(rows: Sequence[RunRow], path: Path) -> None:
    """One row per run, with a header."""
    with CsvLog(path) as log:
        for r in rows:
            log.write(r)


class CsvLog:
    """``experiment.csv`` written as the runs finish: the header when opened, then each row flushed
    as it comes (use ``with``), so an experiment stopped midway keeps every run it finished.
    Opening raises ``OSError`` when the file cannot be written."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows = 0
        self._file = path.open("w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=COLUMNS)
        self._writer.writeheader()
        self._file.flush()

    def write(self, row: RunRow) -> None:
        """Append one run's row and flush it to the file."""
        self._writer.writerow(asdict(row))
        self._file.flush()
        self.rows += 1

    def close(self) -> None:
        """Close the file (idempotent)."""
        self._file.close()

    def __enter__(self) -> CsvLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _by_config(rows: Sequence[RunRow]) -> dict[str, list[RunRow]]:
    out: dict[str, list[RunRow]] = {}
    for r in rows:
        out.setdefault(r.configuration, []).append(r)
    return out


def _mean_sd(vals: Sequence[float]) -> tuple[float, float]:
    return (statistics.fmean(vals), statistics.stdev(vals) if len(vals) > 1 else 0.0)


def summary_table(rows: Sequence[RunRow]) -> str:
    """Means (± standard deviation) per configuration."""
    lines = [
        f"{'config':<8} {'runs':>4} {'ok':>3} {'task time (s)':>16} {'interaction (s)':>17} {'sync (s)':>14}"
        f" {'alloc (s)':>14} {'term (s)':>14} {'messages':>9} {'form. err (mm)':>15}"
    ]
    for name, rs in _by_config(rows).items():

        def ms(attr: str, digits: int = 2, rs: list[RunRow] = rs) -> str:
            m, sd = _mean_sd([getattr(r, attr) for r in rs])
            return f"{m:.{digits}f} ± {sd:.{digits}f}"

        lines.append(
            f"{name:<8} {len(rs):>4} {sum(r.success for r in rs):>3} {ms('task_s'):>16} {ms('interaction_s', 3):>17}"
            f" {ms('synchronization_s', 3):>14} {ms('allocation_s', 3):>14} {ms('termination_s', 3):>14}"
            f" {statistics.fmean([r.messages for r in rs]):>9.1f} {ms('formation_error_mm', 0):>15}"
        )
    return "\n".join(lines)


def runs_label(n: int) -> str:
    """``1 run``, ``5 runs``."""
    return f"{n} run" if n == 1 else f"{n} runs"


def plot_experiment(rows: Sequence[RunRow], path: Path, title: str = "") -> None:
    """Task time per configuration (right axis) and interaction, synchronization and allocation
    time (left axis), in the spirit of the paper's Fig. 3 (needs matplotlib)."""
    import matplotlib.pyplot as plt

    fig = experiment_figure(rows, title)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def experiment_figure(rows: Sequence[RunRow], title: str = "") -> Any:
    """The matplotlib figure of :func:`plot_experiment` (the caller closes it).

    Configurations are categories, not a scale: each series is markers with mean ± standard
    deviation error bars, offset a little per series so they do not hide each other, and nothing
    joins one configuration to the next.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _by_config(rows)
    names = list(groups)
    x = list(range(len(names)))
    fig, left = plt.subplots(figsize=(9, 4.5))
    series = (
        ("interaction_s", "interaction time", "o", -0.15),
        ("synchronization_s", "synchronization time", "s", -0.05),
        ("allocation_s", "allocation time", "^", 0.05),
    )
    for attr, label, marker, dx in series:
        stats = [_mean_sd([getattr(r, attr) for r in groups[n]]) for n in names]
        left.errorbar(
            [i + dx for i in x],
            [m for m, _ in stats],
            yerr=[sd for _, sd in stats],
            fmt=marker,
            linestyle="none",
            capsize=3,
            label=label,
        )
    left.set_ylabel("time in interactions (s, robot time, mean per robot)")
    left.set_xlabel("configuration")
    left.set_xticks(x, names)
    left.set_xlim(-0.5, len(names) - 0.5)
    right = left.twinx()
    task = [_mean_sd([r.task_s for r in groups[n]]) for n in names]
    right.errorbar(
        [i + 0.15 for i in x],
        [m for m, _ in task],
        yerr=[sd for _, sd in task],
        fmt="D",
        linestyle="none",
        color="black",
        capsize=4,
        label="task time",
    )
    right.set_ylabel("task time (s)")
    handles = left.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
    labels = left.get_legend_handles_labels()[1] + right.get_legend_handles_labels()[1]
    left.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=4, fontsize=8, frameon=False)
    left.set_ylim(bottom=0)
    counts = sorted({len(rs) for rs in groups.values()})
    runs = runs_label(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]} runs"
    left.set_title(title or f"task time and interaction time per configuration ({runs} each, mean ± sd)")
    left.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    return fig
