"""The launcher (``usv-formation ros-run`` / ``panama``) with real processes over DDS: the README's
main job end to end, and supervision as ``ros2 launch`` does it: a node killed mid-run gets one
line and the run goes on (the misses show in the summary), ``--respawn`` brings it back, Ctrl-C
stops everything and exits 130 with a readable bag, a dead sim is one error line."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import wait_for  # noqa: E402 - test/ is on sys.path under pytest
from ros_domains import module_domain  # noqa: E402
from usv_formation.analysis.ros_run import lockstep_misses, run_ros_scenario
from usv_formation.ros.bag_reader import read_bag, read_bag_mcap

DOMAIN = module_domain(46)  # this module's own ROS_DOMAIN_ID (conftest's fixtures follow it)
REPO = Path(__file__).resolve().parents[1]
PID_LINE = re.compile(r"\[ros-run\] (\S+) (?:started|respawned \(respawn \d+\)), pid (\d+)")


def _alive(pids):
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

    real_popen = subprocess.Popen

    def recording_popen(*a, **kw):
        p = real_popen(*a, **kw)
        started.append(p.pid)
        return p

    monkeypatch.setattr(subprocess, "Popen", recording_popen)
    summary = run_ros_scenario("triangle_static", tmp_path / "run", seed=0, timeout_s=240, echo=lambda *_: None)
    assert len(started) == 5  # sim, leader, three followers: each its own process
    assert not _alive(started), "launcher left processes behind"
    assert summary["outcome"] == "success", summary
    assert max(summary["final_follower_error_m"]) < 2.0
    assert min(summary["min_clearance_followers_m"]) > 2.425
    assert (tmp_path / "run" / "triangle_static.png").stat().st_size > 10_000
    a, b = read_bag(summary["bag"]), read_bag_mcap(summary["bag"])
    for topic in ("/leader/odom", "/follower_1/scan", "/follower_3/cmd", "/formation/expected", "/clock"):
        assert len(a[topic]) > 100 and len(a[topic]) == len(b[topic]), topic
    # nobody died, nobody was respawned; the summary says so per node
    nodes = summary["launch"]["nodes"]
    assert sorted(nodes) == ["follower_node_1", "follower_node_2", "follower_node_3", "leader_node", "sim_node"]
    assert all(n["exits"] == [] and n["respawns"] == 0 for n in nodes.values())


# ------------------------------------------------------------------------------ supervision
class LaunchRun:
    """``python -m usv_formation.cli ros-run`` as a process of its own (its own session, so that a
    signal to it reaches it alone, as Ctrl-C reaches the launcher and not the nodes it started)."""

    def __init__(self, env, tmp_path: Path, *args: str):
        self.out_dir = tmp_path / "run"
        self.output = tmp_path / "launcher.out"
        # triangle_static: at least 113 lockstep steps (success at 56.5 s of its 120 s), long enough
        # to act on a run that is under way
        cmd = [sys.executable, "-m", "usv_formation.cli", "ros-run", "--scenario", "triangle_static",
               "--out", str(self.out_dir), "--leader-policy", "los", "--follower-policy", "forca",
               "--timeout", "300", *args]
        self._fh = open(self.output, "w")
        self.proc = subprocess.Popen(cmd, env=env, cwd=str(REPO), stdout=self._fh, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def text(self) -> str:
        return self.output.read_text()

    def pids(self, name: str | None = None) -> list[int]:
        return [int(p) for n, p in PID_LINE.findall(self.text()) if name is None or n == name]

    def wait(self, timeout: float = 300.0) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the launcher did not end within {timeout:.0f} s:\n{self.text()}") from None

    def cleanup(self) -> None:
        """Whatever happened in the test: the launcher and every node it started end."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
        for pid in _alive(self.pids()):
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self._fh.close()


@pytest.fixture
def launch_run(ros_env, tmp_path):
    runs = []

    def start(*args):
        run = LaunchRun(ros_env, tmp_path, *args)
        runs.append(run)
        return run

    try:
        yield start
    finally:
        for run in runs:
            run.cleanup()


def _recorded_bytes(run: LaunchRun) -> int:
    files = list((run.out_dir / "bag").glob("*.mcap"))
    return files[0].stat().st_size if files else 0


def _wait_under_way(run: LaunchRun, timeout: float = 120.0) -> None:
    """Until the sim has stepped: its recording has written a chunk of messages (the recorder
    writes the first one, schemas and about 24 KB of channels included, a second of wall time
    after the first message; 60 KB is that plus some steps of about 6.5 KB each). The file is
    the sim's own evidence of progress, with no DDS discovery between this test and the nodes
    in the way (a probe that matches the sim late would miss a short run)."""
    wait_for(lambda: _recorded_bytes(run) >= 60_000 or run.proc.poll() is not None, timeout,
             what="the sim to record its first steps")
    assert run.proc.poll() is None, f"the launcher ended before the test could act:\n{run.text()}"


def _summary(run: LaunchRun) -> dict:
    return json.loads((run.out_dir / "summary.json").read_text())


# The supervision tests pace the sim in real time (5 steps per wall second: triangle_static's 113
# steps take 23 s) so that a node killed once the run is under way dies mid-run whatever the
# machine's speed; in lockstep the EventsExecutor nodes finish the episode in about 1.5 s, before
# or just after the kill lands.
PACE = ("--realtime-hz", "5")
# The tests that count misses pace a lockstep run instead (at most 5 steps per wall second): a step
# waits for every live node's answer, so only the killed node misses steps; in realtime a node a
# tick (200 ms) late on a busy machine misses one too (once in CI: follower_2 at t = 0.5 s). A
# 3 s timeout keeps the wait for the dead node short (3 timeouts, then it is not waited for).
PACED_LOCKSTEP = ("--pace-hz", "5", "--lockstep-timeout", "3")


def test_a_follower_killed_mid_run_gets_one_line_and_the_run_goes_on(launch_run):
    run = launch_run(*PACED_LOCKSTEP)
    _wait_under_way(run)
    (victim,) = run.pids("follower_node_2")
    os.kill(victim, signal.SIGKILL)
    assert run.wait() == 0, run.text()
    text = run.text()
    assert "Traceback" not in text, text
    died = [line for line in text.splitlines() if "follower_node_2 died" in line]
    assert len(died) == 1, text
    assert "killed by SIGKILL (exit status -9)" in died[0] and "follower_node_2.log" in died[0], died[0]
    assert "the other nodes keep running" in died[0]
    s = _summary(run)
    # the run went on and ended by itself (at its 120 s limit, or earlier if the vessel left holding
    # its last command collided: either is the episode's own end)
    assert s["outcome"] in ("timeout", "collision", "success") and s["interrupted"] is False
    f2 = s["launch"]["nodes"]["follower_node_2"]
    assert f2["exits"] == [-9] and f2["respawns"] == 0 and f2["pids"] == [victim]
    # the sim counted a miss for every step from the kill to the end; the bag shows where: one gap,
    # from after sim time 5 s to the last step that was answered by anybody
    assert f2["misses"] > 0 and sum(g["steps"] for g in f2["gaps"]) == f2["misses"]
    assert len(f2["gaps"]) == 1 and f2["gaps"][0]["from_s"] > 0.0
    assert f2["gaps"][0]["to_s"] == pytest.approx(s["time_s"] - 0.5)
    for name, node in s["launch"]["nodes"].items():  # the sim's count and the bag's agree for everybody
        if name != "sim_node":
            assert node["misses"] == sum(g["steps"] for g in node["gaps"]), (name, node)
    assert "missed steps (sim/status)" in text and "follower_2" in text
    assert not _alive(run.pids()), "launcher left processes behind"


def test_respawn_brings_a_killed_follower_back(launch_run):
    # the sim keeps stepping at the pace once the follower is dead (3 misses), so the respawned
    # process, whose start takes seconds, finds the run still going
    run = launch_run("--respawn", "--respawn-delay", "0.5", *PACED_LOCKSTEP)
    _wait_under_way(run)
    (victim,) = run.pids("follower_node_2")
    os.kill(victim, signal.SIGKILL)
    wait_for(lambda: len(run.pids("follower_node_2")) == 2 or run.proc.poll() is not None, 60,
             what="follower_node_2 to be respawned")
    assert run.wait() == 0, run.text()
    text = run.text()
    assert "Traceback" not in text, text
    assert "follower_node_2 died: killed by SIGKILL (exit status -9); respawning it in 0.5 s (respawn 1)" in text
    old, new = run.pids("follower_node_2")
    assert old == victim and new != victim
    s = _summary(run)
    f2 = s["launch"]["nodes"]["follower_node_2"]
    assert f2["respawns"] == 1 and s["launch"]["respawns_total"] == 1 and f2["pids"] == [old, new]
    assert "respawns: 1" in text
    # one gap while it was away, and answers again after it: the new process drives follower_2 again
    assert f2["misses"] > 0 and len(f2["gaps"]) == 1 and f2["gaps"][0]["from_s"] > 0.0, f2
    assert f2["misses"] == f2["gaps"][0]["steps"]
    gap_end = f2["gaps"][0]["to_s"]
    assert gap_end < s["time_s"] - 0.5, f2
    answers = [t for t, m in read_bag(s["bag"], ["/follower_2/cmd"])["/follower_2/cmd"]]
    assert any(t * 1e-9 > gap_end for t in answers)
    assert not _alive(run.pids()), "launcher left processes behind"


def test_ctrl_c_stops_every_process_keeps_the_bag_and_exits_130(launch_run):
    run = launch_run(*PACE)
    _wait_under_way(run)
    os.killpg(run.proc.pid, signal.SIGINT)  # what Ctrl-C in the launcher's terminal does
    assert run.wait(timeout=60) == 130, run.text()
    text = run.text()
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text
    assert "SIGINT: stopping every node" in text
    assert not _alive(run.pids()), "launcher left processes behind"
    bag = run.out_dir / "bag"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    msgs = read_bag(bag)
    assert meta["message_count"] == sum(len(v) for v in msgs.values()) > 0
    assert len(msgs["/leader/odom"]) >= 2  # the steps before the interrupt
    s = _summary(run)  # the summary of what the bag holds
    assert s["interrupted"] is True and s["time_s"] > 0.0


def test_a_dead_sim_ends_the_run_with_one_error_line(launch_run):
    run = launch_run(*PACE)
    _wait_under_way(run)
    (sim,) = run.pids("sim_node")
    os.kill(sim, signal.SIGKILL)
    assert run.wait(timeout=60) == 1, run.text()
    text = run.text()
    assert "Traceback" not in text, text
    errors = [line for line in text.splitlines() if line.startswith("usv-formation: error:")]
    assert len(errors) == 1 and "sim_node died: killed by SIGKILL (exit status -9)" in errors[0], text
    assert "sim_node.log" in errors[0]
    assert not _alive(run.pids()), "launcher left processes behind"


def test_the_wall_clock_limit_stops_the_run_with_one_error_line(launch_run):
    run = launch_run("--timeout", "1", *PACE)  # passes before the episode can end
    assert run.wait(timeout=90) == 1, run.text()
    text = run.text()
    assert "Traceback" not in text, text
    errors = [line for line in text.splitlines() if line.startswith("usv-formation: error:")]
    assert len(errors) == 1 and "sim_node did not finish within 1 s of wall time" in errors[0], text
    assert not _alive(run.pids()), "launcher left processes behind"


def test_lockstep_misses_of_a_recorded_run_without_a_bag_is_an_error(tmp_path):
    from usv_formation.ros.bag_reader import BagError

    with pytest.raises(BagError, match="does not exist"):
        lockstep_misses(tmp_path / "nope")
