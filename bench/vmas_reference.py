"""Reference throughput of VMAS (Vectorized Multi-Agent Simulator) on CPU.

Runs VMAS's built-in ``navigation`` scenario through its public API
(``vmas.make_env``) with random continuous actions and reports simulation
throughput, as a point of comparison for usv_formation's own simulator.

Configuration (VMAS 1.5.2, ``vmas/scenarios/navigation.py``):

* ``n_agents``      - number of agents (default here 7).
* ``n_lidar_rays``  - rays of each agent's lidar (default here 24).
* ``collisions=True`` - agents are collidable with each other *and* each agent
  carries a ``Lidar`` sensor; in this scenario the lidar only exists when
  ``collisions`` is True. Its entity filter keeps only ``Agent`` instances and
  VMAS's ray casting skips the sensing agent itself, so every agent sees
  exactly the other ``n_agents - 1`` agents as lidar targets. The scenario has
  no obstacles, and the goal landmarks are non-colliding, so they are not
  lidar targets.

All other scenario kwargs are left at their VMAS defaults.

Requires the extra pins in ``requirements-bench.txt``.

Usage::

    python bench/vmas_reference.py
"""

from __future__ import annotations

import json
import time

import torch


def measure_vmas(
    n_envs: int = 1024,
    n_agents: int = 7,
    n_lidar_rays: int = 24,
    steps: int = 200,
    warmup: int = 20,
    seed: int = 0,
) -> dict:
    """Time ``steps`` vectorized steps of the VMAS navigation scenario.

    Each step feeds fresh uniform random continuous actions (drawn with
    ``env.get_random_actions()``, which is seeded by ``seed``) to all agents of
    all ``n_envs`` environments. ``warmup`` untimed steps run first. The
    action sampling is part of the timed loop. Environments are not reset
    during the run (infinite horizon, ``max_steps=None``).

    Returns a dict with ``agent_steps_per_s`` (= env steps/s * n_agents),
    ``env_steps_per_s`` (= n_envs * steps / elapsed seconds) and the
    configuration used.
    """
    import vmas

    device = "cpu"
    with torch.no_grad():
        env = vmas.make_env(
            scenario="navigation",
            num_envs=n_envs,
            device=device,
            continuous_actions=True,
            max_steps=None,
            seed=seed,
            # scenario kwargs
            n_agents=n_agents,
            n_lidar_rays=n_lidar_rays,
            collisions=True,
        )
        env.reset()

        for _ in range(warmup):
            env.step(env.get_random_actions())

        t0 = time.perf_counter()
        for _ in range(steps):
            env.step(env.get_random_actions())
        elapsed = time.perf_counter() - t0

    env_steps_per_s = n_envs * steps / elapsed
    return {
        "agent_steps_per_s": env_steps_per_s * n_agents,
        "env_steps_per_s": env_steps_per_s,
        "n_envs": n_envs,
        "n_agents": n_agents,
        "rays": n_lidar_rays,
        "vmas_version": getattr(vmas, "__version__", "unknown"),
        "torch_threads": torch.get_num_threads(),
    }


if __name__ == "__main__":
    print(json.dumps(measure_vmas(), indent=2))
