"""A scripted way back into the place, and a speed shield, over the learned followers (a probe).

    python bench/reform_probe.py [--model M] --obstacles 5,10 --episodes 1000 --seed 910000 \\
        [--reform [--reform-by law|mpc] [--stuck-s 10] [--fellow-shield S]] [--shield S [--shield-fellows]] [--duration 300] \\
        [--json out.json]

A diagnostic, no policy of the package and no node runs it. It asks how far the two halves of
the trade that every try at the followers met (docs/followers.md) can be taken apart by hand:
evading early, and coming back into the place after. The shipped MHA-MAPPO (or ``--model``)
acts in ``usv-formation evaluate``'s episodes (:func:`usv_formation.learn.evaluate.formation_evaluation`,
episode k on seed + k, the shipped G-PPO leader), and two overrides may replace its commands:

``--reform`` (:func:`reform_command`, from what a follower senses: its odometry, the leader's,
its lidar and the fellows' shared states). A follower that has been more than d_e^2 = 2 m from
its place for ``--stuck-s`` seconds, with the leader home (the task's flag: a follower does not
know the leader's goal, but it sees the leader stopped) and slower than 0.3 m/s, is taken over
until the leader moves on, by the place-keeping law of
:func:`usv_formation.core.guidance.place_command` for a fixed place (the ``mpc`` follower's
nominal law: turn to the place where the turning circle allows and run in on a speed profile
that stops the hull there, else hold the heading until it does; its park from any start is
``test_follower_skills.py``'s). Guards: it stops while a fellow is within ``--fellow-m`` and
50 deg of its bow; with ``--fellow-shield S`` (:func:`fellow_speed_shield`) its speed is the
one of 0, 1, ..., 5 m/s that keeps the widest gap to the fellows where its straight run would
come within 1 m of one inside S s (the fellows run straight on at their shared velocities); and
it hands back to the learned command for the steps in which a lidar return that no fellow
explains is nearer than ``--hazard-m``. ``--reform-by mpc`` takes the ``mpc`` follower's whole
plan instead of its nominal law (:class:`usv_formation.policies.mpc.MPCFollowerPolicy`: 36
modifications of the law run 10 s through the vessel model, the fellows at their shared states,
the discs of the present scan at rest: a planner fresh at each step, as the restart teacher's
``--restart-label mpc``), the same guards on top.

``--shield S`` (:func:`speed_shield`, from the **true** states: the circles' positions and
velocities, which no follower senses). Where the follower run straight on at its commanded speed
would bring its hull within 1 m of a circle inside S s, its speed is replaced by the one of
0, 1, ..., 5 m/s whose straight run keeps the widest gap (with ``--shield-fellows``, to the
circles and to the fellows run straight on at their velocities, and a closing fellow triggers
it too); the rudder is left as it was.

``--duration`` sets the episodes' time limit (the arena's is 150 s).

Reported: the success rate and :func:`usv_formation.learn.evaluate.failure_shares`, per
obstacle count, how often each override acted, and the followers out of their 2 m when an
episode timed out (how many; their median error; the shares with the leader home, taken over,
stopped below 0.3 m/s, held by a fellow ahead, and under the shield at the last step), and how
each got late while the leader held at its goal (:class:`ArrivalHistory`: never back within 2 m,
passed through its place, slid out of it while stopped, or left it under way).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from usv_formation.core.guidance import PlaceKeeping, SteeringParams, heading_rudder, place_command  # noqa: E402
from usv_formation.core.senses import BEAM_ANGLES, follower_senses  # noqa: E402
from usv_formation.core.straight_run import EMPTY_DISC, straight_run_gaps  # noqa: E402
from usv_formation.core.vessel import body_to_world, wrap_angle  # noqa: E402
from usv_formation.learn.evaluate import failure_shares, formation_evaluation, run_formation_episodes  # noqa: E402

HULL_R = 2.425  # m, collision.vessel_radius
PARKED_MPS = 0.3  # m/s: the leader slower than this (at its goal) holds the places still
FELLOW_RETURN_M = 4.0  # m: a lidar return this near a fellow's shared position is that fellow


def reform_command(eta, nu, place, steering, pk):
    """The re-forming followers' command ``(rudder rad, speed m/s)``: the place-keeping law of
    :func:`usv_formation.core.guidance.place_command` for a fixed place (the nominal law of the
    ``mpc`` follower, whose park from any start ``test_follower_skills.py`` checks), on ``eta``,
    ``nu`` (..., 3) and the places (..., 2), with ``steering``'s heading law."""
    zero = np.zeros(place.shape[:-1])
    psi_d, speed = place_command(eta, nu, place, zero, np.zeros(place.shape), steering, pk)
    rudder, _ = heading_rudder(eta[..., 2], nu[..., 2], psi_d, steering)
    return rudder, speed


def fellow_ahead(pos, psi, fellow_xy, within_m: float, half_angle_deg: float = 50.0):
    """(...) bool: a fellow (``fellow_xy`` (..., G, 2)) within ``within_m`` and ``half_angle_deg``
    of the bow of a hull at ``pos`` (..., 2) heading ``psi`` (...)."""
    d = fellow_xy - pos[..., None, :]
    brg = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - psi[..., None])
    return ((np.hypot(d[..., 0], d[..., 1]) < within_m) & (np.abs(brg) < np.deg2rad(half_angle_deg))).any(-1)


def unexplained_return(pos, psi, ranges, range_max, fellow_xy):
    """(...) m: the nearest lidar return (``ranges`` (..., B), 24 beams) that is not within
    ``FELLOW_RETURN_M`` of a fellow's shared position; inf where there is none."""
    ang = psi[..., None] + BEAM_ANGLES
    hits = pos[..., None, :] + ranges[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    near_fellow = (np.linalg.norm(hits[..., :, None, :] - fellow_xy[..., None, :, :], axis=-1)
                   < FELLOW_RETURN_M).any(-1)
    return np.where(~near_fellow & (ranges < range_max - 1e-6), ranges, np.inf).min(-1)


SHIELD_SPEEDS = np.arange(6.0)  # m/s: the shields' candidate speeds, 0, 1, ..., 5


def widest_gap_speed(gaps):
    """The candidate of :data:`SHIELD_SPEEDS` whose straight run keeps the widest gap, from
    ``gaps`` (..., len(SHIELD_SPEEDS)) (the first on a tie: the slower)."""
    return SHIELD_SPEEDS[np.argmax(gaps, axis=-1)]


def speed_shield(cmd, world, horizon_s: float, fellows: bool, margin_m: float = 1.0):
    """``cmd`` (E, F, 2) with the speed replaced where the straight run meets a circle (module
    docstring; true states). Returns ``(cmd, triggered (E, F))``."""
    times = np.arange(1, int(round(horizon_s / world.dt)) + 1) * world.dt
    eta, vel = world.vessels.eta[:, 1:], world.obs["velocity"][:, 1:]
    pos, psi = eta[..., :2], eta[..., 2]
    E, F = psi.shape
    speeds = np.concatenate([cmd[..., 1:2], np.broadcast_to(SHIELD_SPEEDS, (E, F, SHIELD_SPEEDS.size))], -1)
    c = world.circles
    radii = np.where(c[..., 2] > 0, c[..., 2], EMPTY_DISC)
    gap_c = straight_run_gaps(pos, psi, speeds, times, c[:, None, :, :2], world.circle_vel[:, None], radii[:, None], HULL_R)
    triggered = gap_c[..., 0] < margin_m
    score = gap_c[..., 1:]
    if fellows:
        others = np.array([[j for j in range(F) if j != i] for i in range(F)], dtype=int).reshape(F, F - 1)
        gap_f = straight_run_gaps(pos, psi, speeds, times, pos[:, others], vel[:, others],
                                  np.full((E, F, F - 1), HULL_R), HULL_R)
        triggered |= gap_f[..., 0] < margin_m
        score = np.minimum(score, gap_f[..., 1:])
    out = cmd.copy()
    out[..., 1] = np.where(triggered, widest_gap_speed(score), cmd[..., 1])
    return out, triggered


def fellow_speed_shield(senses, speed, horizon_s: float, dt: float = 0.5, margin_m: float = 1.0):
    """``speed`` (E, F) replaced, where the straight run at it brings the hull within ``margin_m``
    of a fellow's hull inside ``horizon_s`` (the fellows run straight on at their shared
    velocities), by the one of 0, 1, ..., 5 m/s that keeps the widest gap. From the senses only.
    Returns ``(speed, triggered)``."""
    s = senses
    E, F = s.shape
    times = np.arange(1, int(round(horizon_s / dt)) + 1) * dt
    pos, psi = s.eta[..., :2], s.eta[..., 2]
    f_vel = body_to_world(s.fellow_eta[..., 2], s.fellow_nu[..., :2])[..., :2]
    speeds = np.concatenate([speed[..., None], np.broadcast_to(SHIELD_SPEEDS, (E, F, SHIELD_SPEEDS.size))], -1)
    gap = straight_run_gaps(pos, psi, speeds, times, s.fellow_eta[..., :2], f_vel,
                            np.full(s.fellow_eta.shape[:-1], HULL_R), HULL_R)
    triggered = gap[..., 0] < margin_m
    return np.where(triggered, widest_gap_speed(gap[..., 1:]), speed), triggered


def run(args, obstacles: int) -> dict:
    from usv_formation.policies import FollowerContext
    from usv_formation.policies.checkpoints import shipped_follower_model
    from usv_formation.policies.mpc import MPCFollowerPolicy

    model = args.model or str(shipped_follower_model(6, "mha_mappo"))
    task, follow = formation_evaluation("mha_mappo", model=model, n_followers=6, obstacles=obstacles,
                                        episodes=args.episodes, seed=args.seed,
                                        arena={"duration": args.duration} if args.duration else None)
    w = task.world
    E, F = w.n_envs, task.n_followers
    held_s = np.zeros((E, F))
    mode = np.zeros((E, F), dtype=int)
    counts = {"taken_over": 0, "reform_steps": 0, "handed_back_steps": 0, "shield_steps": 0,
              "fellow_shield_steps": 0}
    last = {"blocked": np.zeros((E, F), dtype=bool), "shielded": np.zeros((E, F), dtype=bool)}
    late = []  # the followers out of their 2 m at each timeout
    pk = PlaceKeeping()
    mpc_ctx = FollowerContext.from_world(w)
    steering = replace(SteeringParams.from_world(w), heading_gain=pk.heading_gain, yaw_rate_gain=pk.yaw_rate_gain)

    def act(_obs):
        cmd = follow()
        if args.reform:
            s = follower_senses(w)
            pos, psi = s.eta[..., :2], s.eta[..., 2]
            place = w.obs["expected"]  # eqs. 2-3 on the leader's odometry, as place_from_leader
            err = np.linalg.norm(place - pos, axis=-1)
            lead_speed = np.hypot(s.leader_nu[:, 0], s.leader_nu[:, 1])
            parked = np.broadcast_to(((lead_speed < PARKED_MPS) & task.leader_reached)[:, None], (E, F))
            held_s[:] = np.where(parked & (err > 2.0), held_s + w.dt, 0.0)
            start = (held_s >= args.stuck_s) & (mode == 0)
            counts["taken_over"] += int(start.sum())
            mode[start] = 1
            mode[~parked] = 0
            fellow_xy = s.fellow_eta[..., :2]
            rud, spd = reform_command(s.eta, s.nu, place, steering, pk)
            rows = np.flatnonzero((mode > 0).any(axis=1))
            if args.reform_by == "mpc" and rows.size:
                sub = replace(s, t=s.t[rows], eta=s.eta[rows], nu=s.nu[rows], rudder=s.rudder[rows],
                              ranges=s.ranges[rows], leader_eta=s.leader_eta[rows], leader_nu=s.leader_nu[rows],
                              fellow_eta=s.fellow_eta[rows], fellow_nu=s.fellow_nu[rows])
                planned = MPCFollowerPolicy(mpc_ctx, rows.size).act(sub)  # fresh: the present scan at rest
                rud, spd = rud.copy(), spd.copy()
                rud[rows], spd[rows] = planned[..., 0], planned[..., 1]
            ahead = fellow_ahead(pos, psi, fellow_xy, args.fellow_m)
            last["blocked"] = (mode > 0) & ahead
            spd = np.where(ahead, 0.0, spd)
            hazard = unexplained_return(pos, psi, np.asarray(s.ranges, float), s.range_max, fellow_xy) < args.hazard_m
            if args.fellow_shield:
                spd, held = fellow_speed_shield(s, spd, args.fellow_shield)
                counts["fellow_shield_steps"] += int((held & (mode > 0) & ~hazard).sum())
            scripted = (mode > 0) & ~hazard
            counts["reform_steps"] += int(scripted.sum())
            counts["handed_back_steps"] += int(((mode > 0) & hazard).sum())
            cmd = cmd.copy()
            cmd[..., 0] = np.where(scripted, rud, cmd[..., 0])
            cmd[..., 1] = np.where(scripted, spd, cmd[..., 1])
        if args.shield:
            cmd, trig = speed_shield(cmd, w, args.shield, args.shield_fellows)
            counts["shield_steps"] += int(trig.sum())
            last["shielded"] = trig
        return cmd

    history = ArrivalHistory(E, F)

    def on_step(world, ended):
        lead_speed = world.obs["speed"][:, 0]
        history.update(world.obs["follower_error"], world.obs["speed"][:, 1:],
                       task.leader_reached & (lead_speed < PARKED_MPS))
        for e in np.flatnonzero(ended & (world.t >= world.scenario.duration - 1e-6)):
            err = world.obs["follower_error"][e]
            for i in np.flatnonzero(err > 2.0):
                late.append({"leader_home": bool(task.leader_reached[e]), "error_m": float(err[i]),
                             "speed_mps": float(world.obs["speed"][e, 1 + i]), "mode": int(mode[e, i]),
                             "blocked_by_fellow": bool(last["blocked"][e, i]), "shielded": bool(last["shielded"][e, i]),
                             "how": history.how_late(e, i), "closest_held_m": float(history.closest_held[e, i])})

    r = run_formation_episodes(task, act, None, args.seed, 0.5, on_step=on_step)
    return {"obstacles": obstacles, "success_rate": r["success_rate"],
            "failure_classes": failure_shares(r["failures"], args.episodes), "counts": counts,
            "late_followers": late_summary(late)}


class ArrivalHistory:
    """What each follower did with its place while the leader held at its goal (home, slower than
    0.3 m/s), for telling apart the ways a follower ends a timeout out of its 2 m
    (:meth:`how_late`):

    - ``never_back``: not within d_e^2 = 2 m of its place at any step the leader held;
    - ``passed_through``: within 2 m, but never slower than 0.3 m/s there: it ran through the place;
    - ``slid_out``: parked in it (within 2 m, slower than 0.3 m/s) and slower than 0.3 m/s ever
      since its last step within 2 m: it left while stopped, carried by the sway and yaw of its stop;
    - ``left_under_way``: parked in it, and faster than 0.3 m/s at some step since it last was within 2 m."""

    def __init__(self, n_envs: int, n_followers: int):
        shape = (n_envs, n_followers)
        self.was_in = np.zeros(shape, dtype=bool)
        self.parked_in = np.zeros(shape, dtype=bool)
        self.moved_since_in = np.zeros(shape, dtype=bool)
        self.closest_held = np.full(shape, np.inf)  # m: the follower's least error while the leader held

    def update(self, error, speed, leader_held) -> None:
        """One step: the followers' errors and speeds (E, F), whether the leader holds (E,)."""
        held = np.broadcast_to(np.asarray(leader_held, dtype=bool)[:, None], error.shape)
        within = held & (error < 2.0)
        self.was_in |= within
        self.parked_in |= within & (speed < PARKED_MPS)
        self.moved_since_in = np.where(within, False, self.moved_since_in | (speed >= PARKED_MPS))
        self.closest_held = np.where(held, np.minimum(self.closest_held, error), self.closest_held)

    def how_late(self, env: int, follower: int) -> str:
        if not self.was_in[env, follower]:
            return "never_back"
        if not self.parked_in[env, follower]:
            return "passed_through"
        return "left_under_way" if self.moved_since_in[env, follower] else "slid_out"


LATE_KINDS = ("never_back", "passed_through", "slid_out", "left_under_way")


def late_summary(late: list[dict]) -> dict:
    """The followers out of their 2 m when an episode timed out: how many, and their state."""
    if not late:
        return {"n": 0}
    err = np.array([x["error_m"] for x in late])
    return {"n": len(late), "median_error_m": float(np.median(err)),
            "leader_home": float(np.mean([x["leader_home"] for x in late])),
            "taken_over": float(np.mean([x["mode"] > 0 for x in late])),
            "stopped": float(np.mean([x["speed_mps"] < 0.3 for x in late])),
            "blocked_by_fellow": float(np.mean([x["blocked_by_fellow"] for x in late])),
            "shielded": float(np.mean([x["shielded"] for x in late])),
            "how": {k: float(np.mean([x["how"] == k for x in late])) for k in LATE_KINDS},
            # never back: how near it came while the leader held (inf: the leader never held)
            "never_back_closest_m": _quartiles([x["closest_held_m"] for x in late if x["how"] == "never_back"])}


def _quartiles(values) -> list | None:
    v = np.asarray(values, dtype=float)
    return [round(float(q), 2) for q in np.percentile(v, (25, 50, 75))] if v.size else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=None, help="a 6-follower MHA-MAPPO .pt (default: the shipped one)")
    ap.add_argument("--obstacles", default="5,10")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=910000)
    ap.add_argument("--reform", action="store_true")
    ap.add_argument("--stuck-s", type=float, default=10.0)
    ap.add_argument("--reform-by", choices=("law", "mpc"), default="law",
                    help="the way back: the place-keeping law, or the mpc follower's whole plan")
    ap.add_argument("--fellow-m", type=float, default=8.0)
    ap.add_argument("--hazard-m", type=float, default=15.0)
    ap.add_argument("--fellow-shield", type=float, default=0.0,
                    help="s; a re-forming follower's speed kept off the fellows' straight runs; 0: off")
    ap.add_argument("--shield", type=float, default=0.0, help="s; 0: no shield")
    ap.add_argument("--shield-fellows", action="store_true")
    ap.add_argument("--duration", type=float, default=None, help="s; the episodes' time limit (default: the arena's 150 s)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.shield < 0 or (args.shield and args.shield < 0.5):
        ap.error(f"--shield must be 0 (off) or at least one control period, 0.5 s; got {args.shield}")
    try:
        counts = [int(x) for x in args.obstacles.split(",")]
    except ValueError:
        ap.error(f"--obstacles must be comma-separated integers, got {args.obstacles!r}")
    results = []
    for n in counts:
        res = run(args, n)
        results.append(res)
        fc = ", ".join(f"{k} {v:.3f}" for k, v in sorted(res["failure_classes"].items()))
        print(f"{n} obstacles: success {res['success_rate']:.3f}; {fc}; {res['counts']}; late followers "
              f"{res['late_followers']}", flush=True)
    write_json(args.json, {"args": vars(args), "results": results}, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
