"""The architecture's layering, enforced on the source."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BITE = ROOT / "bite"


def imports(path: Path) -> list[tuple[int, str]]:
    """Every module a file imports, relative imports resolved against its package."""
    tree = ast.parse(path.read_text())
    pkg = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            out.append((node.lineno, name))
    return out


def offenders(folder: Path, allowed: tuple[str, ...]) -> list[str]:
    bad = []
    for py in sorted(folder.rglob("*.py")):
        for line, mod in imports(py):
            if mod.startswith("bite") and not mod.startswith(allowed):
                bad.append(f"{py.relative_to(ROOT)}:{line} imports {mod}")
    return bad


def test_kernel_imports_nothing_outside_itself() -> None:
    """bite/kernel is self-contained: no other part of bite, and no zenoh."""
    assert offenders(BITE / "kernel", ("bite.kernel",)) == []
    assert not [m for p in (BITE / "kernel").rglob("*.py") for _, m in imports(p) if m.startswith("zenoh")]


def test_only_the_bus_imports_zenoh() -> None:
    """zenoh is imported in bite/bus and nowhere else (cli included)."""
    bad = [
        f"{p.relative_to(ROOT)}:{line}"
        for folder in (BITE, ROOT / "cli")
        for p in folder.rglob("*.py")
        for line, m in imports(p)
        if m.split(".")[0] == "zenoh" and "bus" not in p.relative_to(ROOT).parts
    ]
    assert bad == []


def test_robots_know_nothing_of_teams() -> None:
    """bite/robots imports only itself and the error root (no kernel, bus, interactions, world model)."""
    assert offenders(BITE / "robots", ("bite.robots", "bite.errors")) == []


def test_interactions_and_worldmodel_use_only_kernel_and_bus() -> None:
    """Protocols and the world model see the kernel's and bus's interfaces, not each other."""
    allowed = ("bite.kernel", "bite.bus", "bite.errors")
    assert offenders(BITE / "interactions", (*allowed, "bite.interactions")) == []
    assert offenders(BITE / "worldmodel", (*allowed, "bite.worldmodel")) == []


def test_public_surface_is_declared() -> None:
    """Every package lists what users may touch in __all__, and every name exists."""
    import importlib

    for pkg in ("bite", "bite.kernel", "bite.bus", "bite.spec", "bite.worldmodel", "bite.robots", "bite.interactions"):
        mod = importlib.import_module(pkg)
        assert mod.__all__, pkg
        for name in mod.__all__:
            assert hasattr(mod, name), f"{pkg}.{name}"


def test_graph_pictures_and_the_monitor_declare_their_surface_and_layer() -> None:
    """bite.graphview draws from the spec and kernel only (no bus); both packages declare __all__."""
    import importlib

    assert offenders(BITE / "graphview", ("bite.graphview", "bite.kernel", "bite.spec", "bite.errors")) == []
    for pkg in ("bite.graphview", "bite.monitor"):
        mod = importlib.import_module(pkg)
        assert mod.__all__ and all(hasattr(mod, name) for name in mod.__all__), pkg


def test_a_kinematic_agent_loads_no_aibo_camera_stack() -> None:
    """bite-agent imports the AIBO stack (numpy, Pillow: about 15 MB) only when it drives an AIBO."""
    import subprocess
    import sys

    code = "import sys, bite_cli.agent, bite.agent.assembly; print(sorted({'numpy', 'PIL'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout
