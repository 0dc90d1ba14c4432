"""package.xml declares what the package imports: every third-party top-level import of
usv_formation/ is an <exec_depend> (by its rosdep key) or on package.xml's pip-only list, so
`rosdep install` (plus pip for the pip-only ones) leaves no node without its modules."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from usv_formation.learn.evaluate import EPISODE_RECORDS, sidecar_summary

REPO = Path(__file__).resolve().parents[1]

# import name -> the rosdep key that provides it (ros/rosdistro rosdep/python.yaml, checked at
# commit 8468e88ccd); ROS packages are their own keys. Indirect imports count too: tensorboard
# is what torch.utils.tensorboard imports.
ROSDEP_KEY = {
    "numpy": "python3-numpy", "yaml": "python3-yaml", "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm",
    "numba": "python3-numba", "torch": "python3-torch", "tensorboard": "python3-tensorboard-pip",
    "gymnasium": "python3-gymnasium-pip", "stable_baselines3": "python3-stable-baselines3-pip",
    "rosbags": "python3-rosbags-pip", "mcap": "mcap-ros2-support", "mcap_ros2": "mcap-ros2-support",
}
# import name -> PyPI name, for the ones without a rosdep key
PIP_ONLY = {"pettingzoo": "pettingzoo", "pyais": "pyais"}
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "std_srvs", "geometry_msgs", "nav_msgs",
                "sensor_msgs", "visualization_msgs", "rosgraph_msgs", "rosidl_parser"}
INDIRECT = {"tensorboard": "torch.utils.tensorboard"}  # imported through another package


def _imports() -> dict[str, str]:
    """Third-party top-level module -> one file importing it (absolute imports in usv_formation/)."""
    found: dict[str, str] = {}
    for path in sorted((REPO / "usv_formation").rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                for indirect, via in INDIRECT.items():
                    if name == via or name.startswith(via + "."):
                        found.setdefault(indirect, str(path.relative_to(REPO)))
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "usv_formation":
                    found.setdefault(top, str(path.relative_to(REPO)))
    return found


def _package_xml():
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring((REPO / "package.xml").read_text(), parser=parser)
    exec_deps = {e.text.strip() for e in root.iter("exec_depend")} | {e.text.strip() for e in root.iter("depend")}
    pip_only = set()
    for c in root.iter(ET.Comment):
        m = re.match(r"\s*pip-only:\s*([^\n]*)", c.text or "")
        if m:
            pip_only |= set(m.group(1).split())
    return root, exec_deps, pip_only


def test_package_xml_is_a_format_3_ament_python_package_catkin_pkg_parses():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(REPO / "package.xml"))  # what colcon and rosdep read
    assert pkg.name == "usv_formation" and pkg.package_format == 3
    assert [e.content for e in pkg.exports if e.tagname == "build_type"] == ["ament_python"]
    assert {d.name for d in pkg.exec_depends} == _package_xml()[1]


def test_every_third_party_import_is_declared_by_rosdep_key_or_as_pip_only():
    _, exec_deps, pip_only = _package_xml()
    imports = _imports()
    assert "torch" in imports and "rclpy" in imports  # the scan sees the package's imports at all
    missing = []
    for module, where in sorted(imports.items()):
        if module in ROS_PACKAGES:
            ok = module in exec_deps
            want = f"<exec_depend>{module}</exec_depend>"
        elif module in ROSDEP_KEY:
            ok = ROSDEP_KEY[module] in exec_deps
            want = f"<exec_depend>{ROSDEP_KEY[module]}</exec_depend>"
        elif module in PIP_ONLY:
            ok = PIP_ONLY[module] in pip_only
            want = f"'{PIP_ONLY[module]}' on the pip-only comment"
        else:
            ok, want = False, "a rosdep key (or the pip-only list) and an entry in this test's maps"
        if not ok:
            missing.append(f"{module} (imported in {where}): needs {want}")
    assert not missing, "package.xml lacks:\n" + "\n".join(missing)


def test_nothing_declared_that_the_package_does_not_use():
    _, exec_deps, pip_only = _package_xml()
    imports = set(_imports())
    used = {ROSDEP_KEY[m] for m in imports if m in ROSDEP_KEY} | (imports & ROS_PACKAGES)
    assert exec_deps - used == set()
    assert pip_only == {PIP_ONLY[m] for m in imports if m in PIP_ONLY}


def test_pip_only_packages_are_pinned_in_requirements():
    _, _, pip_only = _package_xml()
    pinned = {re.split(r"[=<>\[ ]", line.strip())[0].lower() for line in (REPO / "requirements.txt").read_text().splitlines()
              if line.strip() and not line.startswith("#")}
    assert pip_only and pip_only <= pinned, pip_only - pinned


def test_shipped_models_match_their_sidecars():
    """Every shipped model has a JSON sidecar that says how it was made (``reproduce`` or
    ``lineage``), and where the sidecar records the weights' sha256 it is that of the file next
    to it: a model copied in without its sidecar (or the other way round) fails here."""
    import hashlib
    import json

    models = REPO / "usv_formation" / "models"
    weights = sorted(list(models.glob("*.pt")) + list(models.glob("*.zip")))
    assert len(weights) >= 11, weights  # the leaders (3) and the followers (2 algorithms x 4 sizes)
    for w in weights:
        side = w.with_suffix(".json")
        assert side.is_file(), f"{w.name} has no sidecar"
        meta = json.loads(side.read_text())
        assert meta.get("reproduce") or meta.get("lineage"), f"{side.name} records no command that made it"
        if "sha256" in meta:
            assert meta["sha256"] == hashlib.sha256(w.read_bytes()).hexdigest(), f"{side.name}: sha256 is not {w.name}'s"
        # every node reads its sidecar at start-up: evaluations are summaries, not episode lists
        for key, block in meta.items():
            for row in (block.get("per_obstacle_count") or {}).values() if isinstance(block, dict) else ():
                assert not set(row) & set(EPISODE_RECORDS), f"{side.name}: {key} lists episodes"


def test_sidecar_summary_drops_the_episode_records():
    row = {"model": "m.pt", "policy": "mappo", "obstacles": 5, "success_rate": 0.5, "episode_outcomes": ["success"],
           "episode_steps": [3], "failures": [{"kind": "timeout_unformed"}]}
    assert sidecar_summary(row) == {"obstacles": 5, "success_rate": 0.5}
