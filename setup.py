"""ament_python package set-up for usv_formation (also a plain pip-installable package)."""

from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE = "usv_formation"


def data_tree(folder):
    """Install every file of ``folder`` under share/usv_formation/<folder>, keeping sub-folders."""
    out = {}
    for path in glob(os.path.join(folder, "**", "*"), recursive=True):
        if os.path.isfile(path):
            out.setdefault(os.path.join("share", PACKAGE, os.path.dirname(path)), []).append(path)
    return sorted(out.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    # the package and all its sub-packages (core, policies, learn, ros, ais, analysis); not test/, bench/
    packages=find_packages(include=[PACKAGE, PACKAGE + ".*"]),
    package_data={PACKAGE: ["models/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ]
    + data_tree("params")
    + data_tree("msg_docs")
    + data_tree("foxglove"),  # the Foxglove layout for recorded bags (docs/foxglove.md)
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="usv_formation maintainers",
    maintainer_email="maintainers@usv-formation.org",
    description="USV formation navigation with hybrid deep RL (G-PPO + MHA-MAPPO), ROS 2 Jazzy.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "usv-formation = usv_formation.cli:main",
            "sim_node = usv_formation.ros.sim_node:main",
            "leader_node = usv_formation.ros.leader_node:main",
            "follower_node = usv_formation.ros.follower_node:main",
            "replay_node = usv_formation.ros.replay_node:main",
            "trainer_node = usv_formation.ros.trainer_node:main",
        ],
    },
)
