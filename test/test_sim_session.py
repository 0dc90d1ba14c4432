"""``ros.sim_session``, the ROS-free half of sim_node: no rclpy, the parameter checks, and the
lockstep / realtime bookkeeping driven by hand (no DDS, no timers: a fake io records the calls)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from usv_formation.ros.sim_session import PARAMETERS, SimConfigError, SimSession, check_config, check_value

REPO = Path(__file__).resolve().parents[1]


def NAMES(n):
    return ["leader"] + [f"follower_{i}" for i in range(1, n + 1)]


def _bad():
    raise ValueError("not finite: nan")


def test_loads_no_rclpy_and_no_message_package():
    probe = ("import json, sys; import usv_formation.ros.sim_session; "
             "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
             "('rclpy', 'builtin_interfaces', 'rcl_interfaces') or m.split('.')[0].endswith('_msgs'))))")
    run = subprocess.run([sys.executable, "-c", probe], cwd=str(REPO), capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-4000:]
    assert json.loads(run.stdout.strip().splitlines()[-1]) == []


class FakeIO:
    def __init__(self):
        self.calls: list[str] = []
        self.episodes: list[dict] = []
        self.logs: list[tuple[str, str]] = []

    def publish_observation(self, record):
        self.calls.append("obs" if record else "republish")

    def publish_markers(self):
        self.calls.append("markers")

    def announce_episode(self, info):
        self.calls.append("episode")
        self.episodes.append(info)

    def rearm_timer(self):
        self.calls.append("arm")

    def stop_timers(self):
        self.calls.append("stop")

    def log(self, level, text):
        self.logs.append((level, text))


def _config(**kw):
    raw = {name: check_value(name, kw.get(name, spec[0])) for name, spec in PARAMETERS.items()}
    return check_config(raw)


def test_parameter_checks_name_the_parameter(tmp_path):
    assert check_value("rate_hz", 20) == 20.0 and isinstance(check_value("rate_hz", 20), float)
    for name, value, what in (("rate_hz", -1, "out of range"), ("seed", -3, "out of range"),
                              ("lockstep_timeout_s", "x", "must be a number")):
        with pytest.raises(SimConfigError, match=f"parameter '{name}'.*{what}"):
            check_value(name, value)
    for kw, what in (({"mode": "fast"}, "parameter 'mode'"), ({"dead_agent_policy": "x"}, "'dead_agent_policy'"),
                     ({"scenario": "no_such_scenario"}, "parameter 'scenario'"),
                     ({"record": str(tmp_path)}, "exists already")):
        with pytest.raises(SimConfigError, match=what):
            _config(**kw)
    assert _config()["_scenario"].name == "triangle_static"


def test_lockstep_answers_misses_dead_agents_and_stale_commands():
    io = FakeIO()
    sim = SimSession(_config(dead_after_misses=2, dead_agent_policy="stop"), io, NAMES)
    sim.start()
    # the episode is announced before its first observation goes out
    assert io.calls == ["markers", "episode", "obs", "arm"] and sim.vessels == NAMES(3)
    assert io.episodes == [{"episode": 1, "seed": 0, "scenario": "triangle_static", "stamp_ns": 0, "mode": "lockstep"}]
    dt = sim.dt_ns
    for i in range(4):
        assert sim.total_steps == 0
        sim.command(i, 0, lambda: (0.1, 2.0))
    assert sim.total_steps == 1 and sim.now_ns == dt and io.calls[-2:] == ["obs", "arm"]
    sim.command(0, 0, lambda: (0.0, 1.0))  # an answer to the old observation: stale
    assert sim.n_stale == 1
    sim.command(0, dt, lambda: (9.0, 9.0))  # clamped
    assert sim.n_clamped == 1 and sim.cmd[0] == [sim.rudder_max, sim.speed_max]
    sim.command(1, dt, _bad)  # rejected: still an answer
    assert sim.n_rejected == 1 and sim.answered[1] and not sim.valid[1]
    sim.command(2, dt, lambda: (0.0, 1.0))
    assert sim.total_steps == 1  # follower_3 has not answered yet
    sim._deadline = 0.0
    sim.timeout()  # follower_3 misses step 1
    assert sim.total_steps == 2 and sim.misses == [0, 0, 0, 1]
    for i in range(3):
        sim.command(i, 2 * dt, lambda: (0.0, 1.0))
    sim._deadline = 0.0
    sim.timeout()  # second miss in a row: dead
    assert sim.status()["dead"] == ["follower_3"] and any("no longer waited for" in t for _, t in io.logs)
    for i in range(3):
        sim.command(i, 3 * dt, lambda: (0.0, 1.0))
    assert sim.total_steps == 4 and sim.misses == [0, 0, 0, 3]  # not waited for, misses still counted
    sim.command(3, 4 * dt, lambda: (0.0, 1.0))  # it answers again: active
    assert sim.status()["dead"] == []
    # at a timeout with nobody answering the world does not advance; the observation goes out again
    n = sim.total_steps
    for i in range(4):
        sim.answered[i] = False
    sim._deadline = 0.0
    sim.timeout()
    assert sim.total_steps == n and sim.waiting and io.calls[-1] == "republish"
    ok, msg = sim.reset()
    assert ok and msg == "episode 2 started with seed 1" and sim.k == 0 and sim.now_ns == (n + 1) * dt
    # announced from the stamp of its first observation on, before that observation
    assert io.episodes[-1] == {"episode": 2, "seed": 1, "scenario": "triangle_static", "stamp_ns": (n + 1) * dt,
                               "mode": "lockstep"}
    assert io.calls[-3:] == ["episode", "obs", "arm"]
    sim.command(0, n * dt, lambda: (0.0, 1.0))  # late answer to the ended episode: dropped silently
    assert sim.n_stale == 1


def test_realtime_clock_waits_for_every_first_command_or_start_wait_s():
    io = FakeIO()
    sim = SimSession(_config(mode="realtime", start_wait_s=30.0), io, NAMES)
    sim.start()
    sim.command(0, 0, lambda: (0.0, 2.0))
    sim.command(2, 0, lambda: (0.1, 2.0))
    for _ in range(5):  # two of four have answered: the first observation goes out again, no step, no miss
        sim.tick()
    assert sim.total_steps == 0 and sim.misses == [0, 0, 0, 0] and sim.status()["waiting_for_agents"]
    assert io.calls[-5:] == ["republish"] * 5
    sim.command(1, 0, lambda: (0.0, 2.0))
    sim.command(3, 0, _bad)  # even a rejected command says the agent is there
    sim.tick()
    assert sim.total_steps == 1 and sim.misses == [0, 0, 0, 0] and not sim.status()["waiting_for_agents"]
    assert io.calls[-1] == "obs"
    # nobody answers at all: the world moves on once start_wait_s has passed since start()
    io2 = FakeIO()
    quiet = SimSession(_config(mode="realtime", start_wait_s=30.0), io2, NAMES)
    quiet.start()
    quiet.tick()
    assert quiet.total_steps == 0
    quiet._started -= 30.0  # as if 30 s of wall time had gone by
    quiet.tick()
    assert quiet.total_steps == 1 and quiet.misses == [1, 1, 1, 1]
    # after the first step the gate is gone: a vessel that falls silent is counted at once
    sim.command(0, 1, lambda: (0.0, 2.0))
    sim.tick()
    assert sim.total_steps == 2 and sim.misses == [0, 1, 1, 1]


def test_realtime_ticks_and_max_steps():
    io = FakeIO()
    sim = SimSession(_config(mode="realtime", max_steps=3, start_wait_s=0.0), io, NAMES)
    sim.start()
    sim.command(0, 5, lambda: (0.0, 2.0))
    sim.command(0, 4, lambda: (0.0, 2.0))  # older than its previous one: stale
    assert sim.n_stale == 1
    sim.tick()
    assert sim.misses == [0, 1, 1, 1] and sim.total_steps == 1
    sim.tick()
    sim.tick()
    assert sim.done and sim.exit_reason == "max_steps" and io.calls[-1] == "stop"
    sim.tick()
    assert sim.total_steps == 3
    assert sim.status()["total_steps"] == 3 and sim.status()["mode"] == "realtime"


def test_paced_lockstep_steps_at_the_pace_tick_and_counts_no_miss_for_a_late_answer():
    io = FakeIO()
    sim = SimSession(_config(max_rate_hz=5.0), io, NAMES)
    assert sim.paced and not SimSession(_config(), FakeIO(), NAMES).paced
    sim.start()
    sim.pace()  # nobody has answered: the pace tick does nothing
    assert sim.total_steps == 0
    for i in range(4):
        sim.command(i, 0, lambda: (0.1, 2.0))
    assert sim.total_steps == 0  # all answers in: the step waits for the pace timer
    sim._deadline = 0.0
    sim.timeout()  # a lockstep timeout while the step waits for its tick: no miss, no step
    assert sim.total_steps == 0 and sim.misses == [0, 0, 0, 0]
    sim.pace()
    assert sim.total_steps == 1 and sim.misses == [0, 0, 0, 0] and io.calls[-2:] == ["obs", "arm"]
    dt = sim.dt_ns
    for i in range(3):
        sim.command(i, dt, lambda: (0.1, 2.0))
    for _ in range(3):  # follower_3 is late by three ticks: the world waits, nobody misses
        sim.pace()
    assert sim.total_steps == 1 and sim.misses == [0, 0, 0, 0]
    sim.command(3, dt, lambda: (0.1, 2.0))
    sim.pace()
    assert sim.total_steps == 2 and sim.misses == [0, 0, 0, 0]
    # a miss only at the lockstep timeout, as unpaced
    for i in range(3):
        sim.command(i, 2 * dt, lambda: (0.1, 2.0))
    sim._deadline = 0.0
    sim.timeout()
    assert sim.total_steps == 3 and sim.misses == [0, 0, 0, 1]
    with pytest.raises(SimConfigError, match="parameter 'max_rate_hz'.*out of range"):
        check_value("max_rate_hz", -1.0)


@pytest.mark.parametrize("park_error, offset_m, surge, outcome", [
    (0.0, 1.5, 0.0, "success"),   # the paper's end: within d_e^2 = 2 m
    (1.0, 1.5, 0.0, "running"),   # the scenario's park: not within 1 m yet
    (1.0, 0.5, 1.0, "running"),   # in place but under way
    (1.0, 0.5, 0.0, "success"),   # parked
])
def test_the_sims_outcome_takes_the_scenarios_park(park_error, offset_m, surge, outcome):
    """sim_node ends a station-keeping episode as core.tasks.FormationTask does (its park_error)."""
    import dataclasses

    import numpy as np

    from usv_formation.core import formation as fm
    from usv_formation.ros.sim_session import OUTCOME_RUNNING

    s = SimSession(_config(scenario="hexagon"), FakeIO(), NAMES)
    s.scenario = sc = dataclasses.replace(s.scenario, park_error=park_error)
    w = s.world
    eta = w.vessels.eta.copy()
    eta[0, 0] = sc.leader_start
    eta[0, 1:, :2] = fm.expected_positions(sc.leader_start[:2], sc.leader_start[2], sc.offsets_d,
                                           sc.offsets_theta) + np.array([offset_m, 0.0])
    eta[0, 1:, 2] = sc.leader_start[2]
    nu = np.zeros_like(eta)
    nu[0, 1:, 0] = surge
    w.vessels.reset(eta, nu)
    w.sense(None)
    got = s._check_outcome()
    assert got == (OUTCOME_RUNNING if outcome == "running" else outcome)
