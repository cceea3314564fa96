"""The driver seam: how bite finds a robot's driver by name, configures it and builds it.

A driver is one module of its own exporting a :class:`DriverPlugin`: its name, its options (a
frozen msgspec Struct, every field defaulted), one ``build`` function, and optionally a ``fleet``
that simulates a whole team for ``bite run``. Plugins are found through the ``bite.drivers``
entry-point group, so a third party ships a driver as its own package::

    [project.entry-points."bite.drivers"]
    mybot = "mybot.driver:DRIVER"

bite's own drivers (kinematic, aibo, player, ros2) register the same way. Loading is lazy: a
plugin's module is imported only when its name is asked for, and a plugin imports its heavy
dependencies (a camera stack, rclpy) only inside ``build`` or ``fleet``.

Options are validated in one place, :func:`driver_options`; a bad one raises
:class:`~bite.errors.ConfigError` naming ``$.driver.<field>``.
"""

from __future__ import annotations

import difflib
import functools
from collections.abc import Callable, Coroutine, Mapping
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import msgspec
import msgspec.inspect

from ..errors import ConfigError
from .driver import Driver

if TYPE_CHECKING:
    from .kinematic import KinematicWorld

__all__ = [
    "CAPABILITIES",
    "Built",
    "DriverChoice",
    "DriverContext",
    "DriverPlugin",
    "Fleet",
    "TeamContext",
    "driver_names",
    "driver_options",
    "plugin",
    "plugins",
    "register",
]

GROUP = "bite.drivers"

Scalar = str | float | int | bool
Service = Callable[[], Coroutine[Any, Any, None]]

CAPABILITIES = frozenset({"head", "camera", "laser", "fiducial", "odometry", "sim_truth"})
"""What a driver may declare: a pannable head, a camera, a laser, fiducials (teammates seen by
their markers), odometry, and a simulator's ground truth."""


class DriverChoice(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Which driver a robot uses, with its options (validated by :func:`driver_options`)."""

    kind: str = "kinematic"
    options: dict[str, Any] = {}

    @classmethod
    def of(cls, value: object) -> DriverChoice:
        """A choice from a name, a flat mapping (``{"kind": "aibo", "model": "ERS-210"}``), a
        nested one (``{"kind": ..., "options": {...}}``) or a choice; anything else is refused."""
        if isinstance(value, DriverChoice):
            return value
        if isinstance(value, str):
            return cls(value)
        if isinstance(value, Mapping):
            rest = {str(k): v for k, v in value.items() if k not in ("kind", "options")}
            nested = value.get("options") or {}
            if not isinstance(nested, Mapping):
                raise ConfigError("Expected `object`, got `" + type(nested).__name__ + "` - at `$.driver.options`")
            kind = value.get("kind", "kinematic")
            if not isinstance(kind, str):
                raise ConfigError(f"Expected `str`, got `{type(kind).__name__}` - at `$.driver.kind`")
            return cls(kind, {**nested, **rest})
        raise ConfigError(f"Expected a driver name or mapping, got `{type(value).__name__}` - at `$.driver`")

    def merged(self, over: DriverChoice) -> DriverChoice:
        """This choice with ``over``'s options on top (same kind)."""
        return DriverChoice(self.kind, {**self.options, **over.options})


@dataclass(frozen=True)
class DriverContext:
    """Where a driver runs: what bite tells it when it builds one robot's driver."""

    robot: str
    robots: tuple[str, ...]
    pose: tuple[float, float, float]  # the spec's start pose: mm, mm, rad
    speed: float  # the robot's clock runs this many times faster than real time (simulations)
    attributes: Mapping[str, Mapping[str, Scalar]] = field(default_factory=dict)  # robot -> spec attributes
    poses: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)  # every robot's start pose
    world: KinematicWorld | None = None  # an in-process team's shared kinematic world


@dataclass
class Built:
    """What a driver's build function returns: the driver, the services it needs running
    beside the agent (cancelled at the agent's end), and a local world to place teammates'
    published poses into (a kinematic robot simulating its own world)."""

    driver: Driver
    services: list[Service] = field(default_factory=list)
    world: KinematicWorld | None = None


@dataclass(frozen=True)
class TeamContext:
    """What ``bite run`` tells a driver's fleet: the robots of the team it simulates."""

    robots: tuple[str, ...]
    poses: Mapping[str, tuple[float, float, float]]
    attributes: Mapping[str, Mapping[str, Scalar]]
    speed: float
    options: Mapping[str, msgspec.Struct]  # robot -> its validated driver options
    workdir: Path  # a temporary folder the fleet may write into, removed after the run
    seed: int = 0
    settings: Any = None  # the caller's driver-specific fleet settings (the AIBO's noise, ports)


class Fleet(Protocol):
    """Simulated robots for a whole team, started by ``bite run`` and closed after it."""

    @property
    def world(self) -> KinematicWorld | None:
        """Ground truth for distances, collisions and plots (may mirror the simulator)."""

    @property
    def services(self) -> list[Service]:
        """What runs while the team runs (a world's ticker, a ground-truth poller)."""

    def options(self, robot: str) -> msgspec.Struct:
        """That robot's driver options, pointing at its simulated robot."""


@dataclass(frozen=True)
class DriverPlugin:
    """One driver, found by name in the ``bite.drivers`` entry-point group."""

    name: str
    options: type[msgspec.Struct]
    build: Callable[[Any, DriverContext], Built]
    summary: str
    fleet: Callable[[TeamContext], AbstractAsyncContextManager[Fleet]] | None = None
    check: Callable[[], str | None] | None = None  # None when usable here, else what to install

    def validate(self, options: Mapping[str, Any]) -> msgspec.Struct:
        """``options`` as this driver's options struct; :class:`ConfigError` names the field."""
        try:
            return msgspec.convert(dict(options), self.options)
        except msgspec.ValidationError as exc:
            raise ConfigError(_under_driver(str(exc))) from None

    def problems(self, options: Mapping[str, Any]) -> list[tuple[str, str]]:
        """Every problem of ``options`` at once, as (field, what is wrong): each unknown field
        (with the closest known one) and each field its type refuses, judged alone."""
        fields = self.options.__struct_fields__
        out = []
        for key, value in options.items():
            if key not in fields:
                near = difflib.get_close_matches(key, fields, n=1)
                hint = f" (did you mean {near[0]}?)" if near else f" ({self.name} takes: {', '.join(fields)})"
                out.append((key, f"unknown option {key!r} of driver {self.name}{hint}"))
                continue
            try:
                msgspec.convert({key: value}, self.options)
            except msgspec.ValidationError as exc:
                out.append((key, str(exc).partition(" - at `")[0] + _choices(self.options, key)))
        return out


def _choices(options: type[msgspec.Struct], key: str) -> str:
    """ " (one of: a, b)" for a field that takes fixed values, else nothing."""
    info = msgspec.inspect.type_info(options)
    assert isinstance(info, msgspec.inspect.StructType)
    kinds = [f.type for f in info.fields if f.name == key]
    kinds = [t for k in kinds for t in (k.types if isinstance(k, msgspec.inspect.UnionType) else (k,))]
    values = [v for t in kinds if isinstance(t, msgspec.inspect.LiteralType) for v in t.values]
    return f" (one of: {', '.join(map(str, values))})" if values else ""


def _under_driver(message: str) -> str:
    # msgspec names paths from the options struct (`$.model`); users write them under the driver
    if "- at `$" in message:
        return message.replace("- at `$", "- at `$.driver", 1)
    return f"{message} - at `$.driver`"


_registered: dict[str, DriverPlugin] = {}


@functools.cache
def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def register(driver: DriverPlugin) -> None:
    """Make ``driver`` known by its name in this process, beside the entry points (a script's
    or a test's own driver; an installed package uses the entry-point group instead)."""
    _registered[driver.name] = driver
    _loaded.cache_clear()


def driver_names() -> list[str]:
    """The names of every registered driver (nothing is imported)."""
    return sorted({*_entry_points(), *_registered})


def plugin(name: str) -> DriverPlugin:
    """The driver registered as ``name``; :class:`ConfigError` names the known ones."""
    return _registered.get(name) or _loaded(name)


@functools.cache
def _loaded(name: str) -> DriverPlugin:
    eps = _entry_points()
    if name not in eps:
        names = driver_names()
        close = difflib.get_close_matches(name, names, n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        known = ", ".join(names) or "none: is bite installed?"
        raise ConfigError(f"unknown driver {name!r}{hint}; drivers: {known} - at `$.driver.kind`")
    try:
        found = eps[name].load()
    except ImportError as exc:
        raise ConfigError(f"driver {name!r} cannot be loaded: {exc} - at `$.driver.kind`") from None
    if not isinstance(found, DriverPlugin):
        raise ConfigError(f"entry point {eps[name].value} is not a bite.robots.DriverPlugin - at `$.driver.kind`")
    if found.name != name:
        raise ConfigError(f"entry point {name!r} names a driver called {found.name!r} - at `$.driver.kind`")
    return found


def plugins() -> dict[str, DriverPlugin]:
    """Every registered driver, loaded."""
    return {n: plugin(n) for n in driver_names()}


def driver_options(kind: str, options: Mapping[str, Any]) -> msgspec.Struct:
    """The validated options of driver ``kind``: the one place driver options are checked."""
    return plugin(kind).validate(options)
