"""A seed run in-process and over DDS ends the same way.

``usv-formation ros-run --scenario random_arena --seed S`` (sim_node, leader_node and six
follower_node processes in lockstep over Fast DDS, the shipped G-PPO leader and MHA-MAPPO
followers) against ``usv-formation evaluate --policy mha_mappo --followers 6 --obstacles 10
--episodes 1 --seed S`` (the same policy classes on the engine's senses): for every seed the
same outcome (success, collision, timeout) at the same step. The sim draws episode S as the
evaluation does, the nodes build the engine's senses from their messages, and lockstep
applies every command to the step it answers, so nothing but float rounding could tell the
two apart. A lockstep miss would (the sim then applies a fallback command): the sim waits up
to 60 s for each answer here (a loaded machine must not decide the test), and the run's
misses are checked to be zero.
"""

from __future__ import annotations

from ros_domains import module_domain  # noqa: E402  (test/ is on sys.path)
import json

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("torch")

from usv_formation.cli import main  # noqa: E402
from usv_formation.learn.evaluate import evaluate_followers  # noqa: E402
from usv_formation.policies.checkpoints import shipped_follower_model  # noqa: E402
from usv_formation.ros.bag_reader import read_bag  # noqa: E402

DOMAIN = module_domain(45)  # this module's own ROS_DOMAIN_ID (conftest's fixtures follow it)
PROCESS_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
SEEDS = [5001, 5002, 5003, 5004, 5005, 5006, 5007, 5008]


@pytest.fixture(scope="module")
def engine_outcomes():
    out = {}
    for s in SEEDS:
        r = evaluate_followers("mha_mappo", model=str(shipped_follower_model(6)), n_followers=6, obstacles=10,
                               episodes=1, seed=s)
        out[s] = (r["episode_outcomes"][0], r["episode_steps"][0])
    return out


def test_seeds_end_the_same_way_in_process_and_over_dds(engine_outcomes, ros_env, tmp_path, monkeypatch):
    for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR", "NUMBA_NUM_THREADS", "OMP_NUM_THREADS"):
        monkeypatch.setenv(k, ros_env[k])
    rows = []
    for s in SEEDS:
        out = tmp_path / f"seed{s}"
        assert main(["ros-run", "--scenario", "random_arena", "--seed", str(s), "--out", str(out),
                     "--timeout", "600", "--lockstep-timeout", "60"]) == 0
        summary = json.loads((out / "summary.json").read_text())
        statuses = [m for _, m in read_bag(out / "bag", ["/sim/status"])["/sim/status"]]
        last = json.loads(statuses[-1].data)
        assert not any(last["misses"].values()), f"seed {s}: lockstep misses {last['misses']}"
        steps = int(round(summary["time_s"] / 0.5))
        rows.append((s, engine_outcomes[s], (summary["outcome"], steps)))
    print("seed: in-process (outcome, step) / over DDS")
    for s, a, b in rows:
        print(f"  {s}: {a} / {b}")
    for s, a, b in rows:
        assert a == b, f"seed {s}: in-process {a}, over DDS {b}"
    # the seeds exercise more than one way of ending (failures included), or the check proves little
    assert len({a[0] for _, a, _ in rows}) >= 2, rows
