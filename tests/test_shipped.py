"""What a user installs: every package and the examples are in the distribution; an example copies out."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from bite.spec.shipped import copy_example, example_names, resolve_spec
from bite_cli.main import app

from conftest import ROOT

DECLARED = """
import json
import setuptools  # first: it provides distutils
from distutils.core import run_setup
dist = run_setup("setup.py", stop_after="config")
print(json.dumps({"packages": dist.packages, "dirs": dist.package_dir, "data": dist.package_data}))
"""


def test_the_distribution_holds_every_package_found_and_the_examples() -> None:
    """Every folder of bite/ with an __init__.py (bite.chaos was once left off a hand-kept list,
    so a wheel lacked it), the commands as bite_cli, and each example with its spec and taskwork."""
    out = subprocess.run([sys.executable, "-c", DECLARED], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    declared = json.loads(out.stdout.strip().splitlines()[-1])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "bite").rglob("__init__.py")}
    assert "bite.chaos" in found and found <= set(declared["packages"])
    assert {"bite_cli", "bite.examples", "bite.examples.formation"} <= set(declared["packages"])
    assert declared["dirs"]["bite_cli"] == "cli" and declared["dirs"]["bite.examples"] == "examples"
    assert "*.yaml" in declared["data"]["bite.examples.formation"]


def test_bite_example_copies_an_example_that_then_checks_and_never_overwrites(tmp_path: Path) -> None:
    """bite example formation DIR writes the spec and its taskwork, which bite check accepts;
    a second copy there is refused (exit 2) and an unknown name lists the shipped ones."""
    assert "formation" in example_names()
    runner = CliRunner()
    r = runner.invoke(app, ["example", "formation", str(tmp_path / "team")])
    assert r.exit_code == 0, r.output
    copied = sorted(p.name for p in (tmp_path / "team").iterdir())
    shipped = sorted(p.name for p in (ROOT / "examples" / "formation").iterdir() if p.suffix in (".py", ".yaml"))
    assert copied == shipped and {"formation.yaml", "formation_tasks.py"} <= set(copied), copied
    for spec in (tmp_path / "team").glob("*.yaml"):  # the formation, and its emergency beside it
        assert runner.invoke(app, ["check", str(spec)]).exit_code == 0, spec
    again = runner.invoke(app, ["example", "formation", str(tmp_path / "team")])
    assert again.exit_code == 2 and "would overwrite" in again.output
    unknown = runner.invoke(app, ["example", "nope", str(tmp_path / "x")])
    assert unknown.exit_code == 2 and "shipped: formation" in unknown.output
    assert not (tmp_path / "x").exists()
    assert copy_example("formation", tmp_path / "other")  # the same through the API


def test_a_spec_argument_may_name_a_shipped_example_from_any_folder(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """`bite check formation` from a folder without such a file finds the shipped example; a file
    of that name in the folder comes first."""
    monkeypatch.chdir(tmp_path)
    assert Path(resolve_spec("formation")).name == "formation.yaml"
    r = CliRunner().invoke(app, ["check", "formation"])
    assert r.exit_code == 0 and "mission     formation" in r.output
    (tmp_path / "formation").write_text("not a spec")
    assert resolve_spec("formation") == "formation"
