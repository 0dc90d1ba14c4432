"""The package's import layering (docs: DESIGN "Layout"): ``core`` is the engine alone (no rclpy,
no torch, nothing of the package outside ``core``), ``policies`` is ROS-free, and no module
imports itself back through others.

(a) and (b) import modules in a fresh interpreter and look at ``sys.modules``; (c) and (d) read
the source with ``ast`` (``scripts/import_graph.py``: imports inside functions count too). Each
check is also run on a case it must reject, so that a check that sees nothing fails.
"""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
import textwrap
from pathlib import Path

from conftest import load_script  # test/ is on sys.path under pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE_DIR = REPO / "usv_formation"


ig = load_script("scripts/import_graph.py")


def _modules_under(subpackage: str) -> list[str]:
    """Every module of ``usv_formation.<subpackage>`` (its __init__ included), from the source tree."""
    root = PACKAGE_DIR / subpackage
    names = [f"usv_formation.{subpackage}"]
    names += [m.name for m in pkgutil.walk_packages([str(root)], prefix=f"usv_formation.{subpackage}.")]
    assert len(names) > 1, f"no modules found under {root}"
    return sorted(names)


# Imports each module given on the command line in turn, in this fresh interpreter, and prints
# {module: [modules it was first to load]}.
_PROBE = textwrap.dedent("""
    import importlib, json, sys
    seen, out = set(sys.modules), {}
    for name in sys.argv[1:]:
        importlib.import_module(name)
        out[name] = sorted(set(sys.modules) - seen)
        seen = set(sys.modules)
    print(json.dumps(out))
""")


def _loaded_by(modules: list[str]) -> dict[str, list[str]]:
    run = subprocess.run([sys.executable, "-c", _PROBE, *modules], cwd=str(REPO), capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, f"importing {modules} failed:\n{run.stderr[-4000:]}"
    return json.loads(run.stdout.strip().splitlines()[-1])


def _is(name: str, top: str) -> bool:
    return name == top or name.startswith(top + ".")


def _core_offences(loaded: dict[str, list[str]]) -> list[str]:
    out = []
    for mod, new in loaded.items():
        bad = [n for n in new if _is(n, "rclpy") or _is(n, "torch")
               or (_is(n, "usv_formation") and n != "usv_formation" and not _is(n, "usv_formation.core"))]
        if bad:
            out.append(f"importing {mod} loads {bad[:8]}{' ...' if len(bad) > 8 else ''}")
    return out


def _rclpy_offences(loaded: dict[str, list[str]]) -> list[str]:
    return [f"importing {mod} loads {[n for n in new if _is(n, 'rclpy')][:8]}"
            for mod, new in loaded.items() if any(_is(n, "rclpy") for n in new)]


# ---------------------------------------------------------------- (a) core loads only core


def test_core_modules_load_no_rclpy_no_torch_and_nothing_of_the_package_outside_core():
    mods = _modules_under("core")
    loaded = _loaded_by(mods)
    assert set(loaded) == set(mods)
    assert not _core_offences(loaded), "\n".join(_core_offences(loaded))


def test_core_check_rejects_what_it_must():
    loaded = _loaded_by(["json", "torch", "usv_formation.analysis.rollout"])
    offences = "\n".join(_core_offences(loaded))
    assert "importing json" not in offences
    assert "importing torch loads ['torch'" in offences
    # analysis.rollout loads the policies and the analysis package: both outside core
    assert "importing usv_formation.analysis.rollout loads" in offences and "usv_formation.policies" in offences


# ---------------------------------------------------------------- (b) policies without rclpy


def test_policies_modules_load_no_rclpy():
    mods = _modules_under("policies")
    loaded = _loaded_by(mods)
    assert set(loaded) == set(mods)
    assert not _rclpy_offences(loaded), "\n".join(_rclpy_offences(loaded))


def test_rclpy_check_rejects_what_it_must():
    offences = _rclpy_offences(_loaded_by(["json", "rclpy"]))
    assert len(offences) == 1 and offences[0].startswith("importing rclpy loads ['rclpy'"), offences


# ---------------------------------------------------------------- (c) no import cycle


def test_no_import_cycle_in_the_package():
    assert len(ig.package_modules()) > 20  # it reads the real package
    cycles = ig.import_cycles()
    assert not cycles, "\n".join(cycles)


def _fake_package(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / "pkg" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root / "pkg"


def test_cycle_check_finds_cycles_through_relative_and_function_level_imports(tmp_path):
    pkg = _fake_package(tmp_path, {
        "__init__.py": "",
        "cli.py": "def main():\n    from .sub import tool\n",
        "sub/__init__.py": "",
        "sub/tool.py": "from ..helpers import util\n",            # tool -> helpers.util
        "helpers/__init__.py": "",
        "helpers/util.py": "def f():\n    import pkg.cli\n",          # util -> cli (absolute, in a function)
        "alone.py": "from . import helpers\nfrom .helpers import util\n",   # no cycle through alone
    })
    cycles = ig.import_cycles(pkg, "pkg")
    assert len(cycles) == 1, cycles
    assert "['pkg.cli', 'pkg.helpers.util', 'pkg.sub.tool']" in cycles[0]
    graph = ig.import_graph(pkg, "pkg")
    assert graph["pkg.alone"] == {"pkg.helpers": 1, "pkg.helpers.util": 2}

    (pkg / "helpers" / "util.py").write_text("import json\n")
    assert ig.import_cycles(pkg, "pkg") == []


# ---------------------------------------------------------------- (d) core's source imports only core


def test_core_source_imports_nothing_of_the_package_outside_core():
    violations = ig.core_violations()
    assert not violations, "\n".join(violations)


def test_core_source_check_rejects_what_it_must(tmp_path):
    pkg = _fake_package(tmp_path, {
        "__init__.py": "",
        "core/__init__.py": "",
        "core/world.py": "from .geometry import x\nfrom . import geometry\nimport numpy\n",   # fine
        "core/geometry.py": "def f():\n    from ..policies import base\n",             # outside, in a function
        "core/tasks.py": "import pkg.analysis.rollout\nfrom pkg import version\n",  # outside, absolute
        "policies/__init__.py": "", "policies/base.py": "",
        "analysis/__init__.py": "", "analysis/rollout.py": "", "version.py": "",
    })
    found = "\n".join(ig.core_violations(pkg, "pkg"))
    assert "pkg.core.geometry imports pkg.policies.base" in found
    assert "pkg.core.tasks imports pkg.analysis.rollout" in found
    assert "pkg.core.tasks imports pkg.version" in found
    assert "core.world" not in found, found


def test_setup_installs_every_subpackage():
    """setup.py's ``packages`` (what ``setup()`` receives) has every folder of usv_formation with an
    ``__init__.py``: core, policies, learn, ros, ais, analysis."""
    probe = ("import json, runpy, setuptools\n"
             "seen = {}\n"
             "setuptools.setup = lambda **kw: seen.update(kw)\n"
             "runpy.run_path('setup.py', run_name='__main__')\n"
             "print(json.dumps(seen['packages']))\n")
    run = subprocess.run([sys.executable, "-c", probe], cwd=str(REPO), capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-4000:]
    packages = set(json.loads(run.stdout.strip().splitlines()[-1]))
    on_disk = {".".join(p.parent.relative_to(REPO).parts) for p in PACKAGE_DIR.rglob("__init__.py")}
    assert {"usv_formation.ais", "usv_formation.analysis", "usv_formation.policies", "usv_formation.core"} <= on_disk
    assert on_disk <= packages, f"not installed: {sorted(on_disk - packages)}"
    assert all(p.startswith("usv_formation") for p in packages), packages
