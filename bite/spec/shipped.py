"""The examples shipped with bite: found where the package is installed, copied out to start from.

A wheel holds each example of the repository's ``examples/`` folder as ``bite/examples/NAME/``
(one spec, ``NAME.yaml``, beside the taskwork it imports); a clone or an editable install finds
them in ``examples/`` beside the package. ``bite example NAME DIR`` copies one into a folder of
the user's, and every command that takes a spec also takes a shipped example's bare name.

Errors: an unknown name, or a folder that cannot take the copy, is a :class:`ExampleError` that
says which and why (nothing is copied then).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from ..errors import ExampleError

__all__ = ["copy_example", "example_names", "example_spec", "resolve_spec"]

_BITE = Path(__file__).resolve().parents[1]  # the bite package (this module is bite/spec/shipped.py)


def _root() -> Path | None:
    for folder in (_BITE / "examples", _BITE.parent / "examples"):  # installed, then a clone
        if folder.is_dir():
            return folder
    return None


def _folders() -> dict[str, Path]:
    root = _root()
    if root is None:
        return {}
    return {p.name: p for p in sorted(root.iterdir()) if (p / f"{p.name}.yaml").is_file()}


def example_names() -> list[str]:
    """The shipped examples' names, sorted."""
    return list(_folders())


def example_spec(name: str) -> Path:
    """The spec file of the shipped example ``name``; :class:`ExampleError` when there is none."""
    folder = _folders().get(name)
    if folder is None:
        known = ", ".join(example_names()) or "none found"
        raise ExampleError(f"no example named {name!r} (shipped: {known})")
    return folder / f"{name}.yaml"


def resolve_spec(spec: str) -> str:
    """``spec`` as given, or, when no such file exists and it is a shipped example's bare name,
    that example's spec file (so ``bite run formation`` works from any folder)."""
    if Path(spec).exists() or spec not in _folders():
        return spec
    return str(example_spec(spec))


def copy_example(name: str, dest: str | Path) -> list[Path]:
    """Copy the shipped example ``name`` into the folder ``dest`` (made if missing); returns the
    files written. A file already there is never overwritten: that is an :class:`ExampleError`,
    raised before anything is copied."""
    source = example_spec(name).parent
    files = [p for p in sorted(source.iterdir()) if p.is_file() and p.suffix in (".yaml", ".yml", ".py", ".md")]
    folder = Path(dest)
    if folder.exists() and not folder.is_dir():
        raise ExampleError(f"{folder} is a file, not a folder")
    taken = [str(folder / p.name) for p in files if (folder / p.name).exists()]
    if taken:
        raise ExampleError(f"would overwrite {', '.join(taken)}; pick another folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return [Path(shutil.copy2(p, folder / p.name)) for p in files]
    except OSError as exc:
        raise ExampleError(f"cannot copy into {folder}: {exc.strerror or exc}") from None
