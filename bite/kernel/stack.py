"""The behavior stack: the root-to-leaf path a robot is executing, one frame per behavior."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field

from .graph import Behavior

__all__ = ["BehaviorStack", "Frame"]

_ids = itertools.count(1)


@dataclass(frozen=True, slots=True)
class Frame:
    """One behavior on the stack, with the subteam that jointly executes it."""

    behavior: Behavior
    subteam: str
    members: frozenset[str]
    path: tuple[str, ...]  # behavior names from the root of the stack to this one, inclusive
    id: int = field(default_factory=_ids.__next__, compare=False)

    @property
    def name(self) -> str:
        """The behavior's name."""
        return self.behavior.name


class BehaviorStack:
    """A list of frames, root first."""

    def __init__(self) -> None:
        self._frames: list[Frame] = []

    def __len__(self) -> int:
        return len(self._frames)

    def __bool__(self) -> bool:
        return bool(self._frames)

    def __iter__(self) -> Iterator[Frame]:
        return iter(self._frames)

    @property
    def live(self) -> list[Frame]:
        """The frames themselves, root first, as the stack changes (for the kernel's loop, which
        reads them on every step; change them only through :meth:`push` and :meth:`pop`)."""
        return self._frames

    @property
    def frames(self) -> tuple[Frame, ...]:
        """The frames, root first."""
        return tuple(self._frames)

    @property
    def top(self) -> Frame:
        """The innermost frame (IndexError when empty)."""
        return self._frames[-1]

    def push(self, behavior: Behavior, subteam: str, members: frozenset[str]) -> Frame:
        """Put ``behavior`` on top, executed by ``subteam``."""
        frames = self._frames
        path = (*frames[-1].path, behavior.name) if frames else (behavior.name,)
        frame = Frame(behavior, subteam, members, path)
        frames.append(frame)
        return frame

    def pop(self) -> Frame:
        """Remove and return the top frame."""
        return self._frames.pop()

    def index(self, frame: Frame) -> int:
        """Position of ``frame`` (by identity), or -1."""
        for i, f in enumerate(self._frames):
            if f.id == frame.id:
                return i
        return -1

    def names(self) -> tuple[str, ...]:
        """Behavior names, root first."""
        return tuple(f.name for f in self._frames)
