"""The layering (docs/conventions.md): the firmware and the plant know nothing of each other.

``ams_fc`` and ``sim_plant`` never import each other; ``mavlink_bridge`` and ``ams_common``
import neither; and none of the four imports ``tools`` (the runners, reports and benchmarks
sit on top of them all). Checked twice: statically, every import statement of the source (inside
functions too) parsed with :mod:`ast`; and at import time, every module of a package
imported in a fresh interpreter, which must not have loaded a forbidden package by any
path (a re-export, an ``importlib`` call, a dependency's side door).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: package → the packages it must never import
FORBIDDEN = {
    "ams_fc": {"sim_plant", "tools"},
    "sim_plant": {"ams_fc", "tools"},
    "mavlink_bridge": {"ams_fc", "sim_plant", "tools"},
    "ams_common": {"ams_fc", "sim_plant", "tools"},
}


def _imported_packages(path: Path) -> set[str]:
    """The top-level packages ``path``'s absolute imports name (relative ones stay home)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.partition(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.partition(".")[0])
    return names


def test_the_static_check_sees_every_kind_of_import(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text(
        "import os.path, sim_plant.plant as p\n"
        "from ams_fc.topics import Topic\n"
        "from . import sibling\n"
        "def f():\n    import mavlink_bridge\n",
        encoding="utf-8",
    )
    assert _imported_packages(source) == {"os", "sim_plant", "ams_fc", "mavlink_bridge"}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_source_file_imports_across_the_layers(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert len(files) > 3, f"{package}: no source found under {ROOT}"
    crossing = {
        str(f.relative_to(ROOT)): sorted(bad)
        for f in files
        if (bad := _imported_packages(f) & FORBIDDEN[package])
    }
    assert crossing == {}


_IMPORT_ALL = """
import importlib, json, pkgutil, sys
package = importlib.import_module(sys.argv[1])
names = [m.name for m in pkgutil.walk_packages(package.__path__, sys.argv[1] + ".")]
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted({m.partition(".")[0] for m in sys.modules})}))
"""


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_importing_every_module_loads_no_forbidden_package(package: str) -> None:
    done = subprocess.run(
        [sys.executable, "-c", _IMPORT_ALL, package],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.splitlines()[-1])
    assert len(result["modules"]) > 3
    assert package in result["loaded"]
    assert set(result["loaded"]) & FORBIDDEN[package] == set()


def test_every_program_reads_its_command_line_with_the_project_parser() -> None:
    """One rule for bad input everywhere (``ams_common.cli.CliParser``: one line, status 2),
    so no program of the packages builds a bare ``argparse.ArgumentParser``."""
    files = [f for package in (*FORBIDDEN, "tools") for f in sorted((ROOT / package).rglob("*.py"))]
    bare = [
        str(f.relative_to(ROOT))
        for f in files
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"), filename=str(f)))
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Attribute)
        and node.func.attr == "ArgumentParser"
    ]
    assert bare == []


def test_what_ams_fc_parses_its_options_with_loads_nothing_heavy() -> None:
    """`ams-fc --help` and a bad option answer before the firmware loads (ams_fc/boot.py):
    the boot module and the options module load neither numba, scipy, filterpy nor the
    firmware, in a fresh interpreter."""
    heavy = ("numba", "scipy", "filterpy", "ams_fc.firmware", "ams_fc.mavlink_fc.process")
    code = (
        "import sys, json; import ams_fc.boot, ams_fc.mavlink_fc.options; "
        f"print(json.dumps([m for m in {heavy!r} if m in sys.modules]))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == []
