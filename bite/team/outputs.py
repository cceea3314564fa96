"""What a command writes: each output checked before the work starts, and a run's JSON summary.

A mission, an experiment or a chaos run can take minutes; an output that cannot be written must
be refused before it starts, not found out after (or as a traceback). :func:`file_problem` and
:func:`folder_problem` say why a path cannot take the output, by trying: a file is opened for
appending (so nothing in it changes) or created and removed again; a folder is made (with its
parents) and a scratch file is created in it. Permissions, read-only mounts and ``/proc`` are
all caught that way, where reading mode bits would pass them.

Errors: the checks raise nothing (each returns the reason as text, None when the path is fine);
:func:`write_json` raises :class:`~bite.errors.OutputError`; :func:`write_run_outputs` and
:func:`write_stopped_outputs` return each output's fate (:class:`Written`), one that failed never
stopping the others.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import msgspec

from ..errors import OutputError

if TYPE_CHECKING:
    from ..robots import KinematicWorld
    from ..spec import Team
    from .runner import TeamReport

__all__ = [
    "Written",
    "file_problem",
    "folder_problem",
    "report_json",
    "stopped_json",
    "write_json",
    "write_run_outputs",
    "write_stopped_outputs",
]


class Written(NamedTuple):
    """One output's fate: where it went, or why it did not."""

    ok: bool
    line: str


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def file_problem(path: str | None, flag: str) -> str | None:
    """Why the file ``path`` (given as ``flag``) cannot be written, or None (also for no path)."""
    if not path:
        return None
    p = Path(path)
    if p.is_dir():
        return f"{flag} {path}: is a folder"
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        return f"{flag} {path}: the folder {parent} does not exist"
    existed = p.exists()
    try:
        with open(p, "a"):
            pass
    except OSError as exc:
        return f"{flag} {path}: cannot be written ({_why(exc)})"
    if not existed:
        try:
            p.unlink()
        except OSError:
            pass  # made and kept: the run writes it anyway
    return None


def folder_problem(path: str, flag: str) -> str | None:
    """Why the folder ``path`` (given as ``flag``) cannot take the outputs, or None; it is made
    (with its parents) when missing."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        return f"{flag} {path}: is a file, not a folder"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return f"{flag} {path}: cannot be written ({_why(exc)})"
    return None


def write_json(path: str | Path, data: object) -> None:
    """Write ``data`` as indented JSON; :class:`~bite.errors.OutputError` naming the file if it fails."""
    try:
        with open(path, "w") as f:
            json.dump(data, f, indent=2)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {_why(exc)}") from None


def report_json(report: TeamReport) -> dict[str, object]:
    """The ``--json`` summary of a finished ``bite run`` (a :class:`~bite.team.runner.TeamReport`)."""
    return {
        "configuration": report.configuration,
        "ok": report.ok,
        "task_s": report.robot_task_s,
        "task_wall_s": report.task_s,
        "speed": report.speed,
        "wall_s": report.wall_s,
        "robots": [
            {
                "robot": r.robot,
                "status": r.status,
                "error": r.error,
                "distance_mm": round(report.distance(r.robot), 1),
                "preemptions": msgspec.to_builtins(r.stats.preemptions),  # interrupts, wall-clock epoch s
                "stats": _wall_clock(msgspec.to_builtins(r.stats)),
            }
            for r in report.reports
        ],
        "collisions": report.world.collisions if report.world else None,
    }


def stopped_json(configuration: str | None, robots: list[str], states: Mapping[str, Any], by: str) -> dict[str, object]:
    """The ``--json`` of a run stopped before its end: each robot's last state as it was shown
    (``states``: robot -> its last published state, if any)."""
    out = []
    for r in robots:
        state = states.get(r)
        out.append(
            {
                "robot": r,
                "status": state.status if state else "not seen",  # "stopped" once its agent stopped
                "stack": list(state.stack) if state else [],
                "pose": list(state.pose) if state else [],
            }
        )
    return {"configuration": configuration, "ok": False, "stopped_by": by, "robots": out}


def _wall_clock(stats: object) -> object:
    """An agent's stats with its one time that reads like the run's own (``task_s``, robot time)
    named for what it is: the agent measures wall-clock seconds (``task_wall_s``)."""
    if isinstance(stats, dict) and "task_s" in stats:
        stats = {("task_wall_s" if k == "task_s" else k): v for k, v in stats.items()}
    return stats


def _plot(report: TeamReport, team: Team, path: str, title: str | None = None) -> Written:
    from .plot import plot_run  # matplotlib, only when a picture is asked for

    try:
        plot_run(report, team, path, title)
    except (OSError, ValueError) as exc:
        return Written(False, f"cannot write the plot {path}: {exc}")
    return Written(True, f"plot written to {path}")


def write_run_outputs(
    report: TeamReport, team: Team, *, json_out: str | None, plot: str | None, record: str | None
) -> list[Written]:
    """Write the outputs of a finished ``bite run``: the JSON summary, the plot (one that fails
    does not stop the other); the recording, already closed by the run, is named."""
    out = []
    if json_out:
        try:
            write_json(json_out, report_json(report))
            out.append(Written(True, f"summary written to {json_out}"))
        except OutputError as exc:
            out.append(Written(False, str(exc)))
    if plot:
        out.append(_plot(report, team, plot))
    if record:
        out.append(Written(True, f"recording written to {record} (bite inspect {record})"))
    return out


def write_stopped_outputs(
    team: Team,
    states: Mapping[str, Any],
    by: str,
    *,
    json_out: str | None,
    plot: str | None,
    record: str | None,
    world: KinematicWorld | None,
    wall_s: float,
    speed: float,
) -> list[Written]:
    """Write what a ``bite run`` stopped by ``by`` (Ctrl-C, SIGTERM) before its end can still give:
    each robot's last state as JSON, the paths walked so far, and whether the recording was
    closed in order (it holds everything up to the stop) or not."""
    from .runner import TeamReport

    out = []
    if json_out:
        try:
            write_json(json_out, stopped_json(team.configuration, list(team.robots), states, by))
            out.append(Written(True, f"what was seen of the stopped run written to {json_out}"))
        except OutputError as exc:
            out.append(Written(False, str(exc)))
    if plot:
        if world is None:
            out.append(Written(False, f"no plot: the run was stopped before its world existed ({plot})"))
        else:
            partial = TeamReport(team.configuration, [], wall_s, speed, world)
            title = f"{team.spec.mission}, configuration {team.configuration}: stopped by {by} after {wall_s:.1f} s"
            out.append(_plot(partial, team, plot, title))
    if record:
        from ..record import is_complete

        if is_complete(record):
            out.append(Written(True, f"recording {record} is complete up to the stop (bite inspect {record})"))
        else:
            why = "it was not closed in order (bite inspect reads it up to its last whole chunk)"
            out.append(Written(False, f"recording {record} is incomplete: {why}"))
    return out
