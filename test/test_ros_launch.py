"""The README's main job end to end: sim, leader and follower processes over DDS, recorded, reported."""

import os

from usv_formation.ros.bag_reader import read_bag, read_bag_mcap
from usv_formation.analysis.ros_run import run_ros_scenario


def _children_alive(pids):
    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
            alive.append(pid)
        except ProcessLookupError:
            pass
    return alive


def test_triangle_scenario_over_ros_forms_up_records_and_cleans_up(ros_env, tmp_path, monkeypatch):
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR"):
        monkeypatch.setenv(k, ros_env[k])
    started = []
    import subprocess

    real_popen = subprocess.Popen

    def recording_popen(*a, **kw):
        p = real_popen(*a, **kw)
        started.append(p.pid)
        return p

    monkeypatch.setattr(subprocess, "Popen", recording_popen)
    summary = run_ros_scenario("triangle_static", tmp_path / "run", seed=0, timeout_s=240, echo=lambda *_: None)
    assert len(started) == 5  # sim, leader, three followers: each its own process
    assert not _children_alive(started), "launcher left processes behind"
    assert summary["outcome"] == "success", summary
    assert max(summary["final_follower_error_m"]) < 2.0
    assert min(summary["min_clearance_followers_m"]) > 2.425
    assert (tmp_path / "run" / "triangle_static.png").stat().st_size > 10_000
    a, b = read_bag(summary["bag"]), read_bag_mcap(summary["bag"])
    for topic in ("/leader/odom", "/follower_1/scan", "/follower_3/cmd", "/formation/expected", "/clock"):
        assert len(a[topic]) > 100 and len(a[topic]) == len(b[topic]), topic
