"""Warm start of the followers' actor by imitation of a teacher (DAgger), before MAPPO.

The teacher is a registered follower policy acting on the followers' senses, so the labels
use nothing the follower cannot sense: ``forca`` (:class:`usv_formation.policies.forca.FORCAPolicy`,
the paper's F-ORCA on the own lidar; the default) or ``mpc``
(:class:`usv_formation.policies.mpc.MPCFollowerPolicy`, our model-predictive follower, which
also reads the fellows' shared states and tracks obstacle motion from scans; about 2.5 times
F-ORCA's success behind the shipped leader, and some 20 times slower to label with).

Why: on this 2-core machine reinforcement learning from a random policy spends most of its
budget in episodes that end in a collision within seconds (measured: all of the first 60
episodes with 6 random followers). F-ORCA (eqs. 19-20) already keeps a formation on open
water, so the actor starts from its behaviour and MAPPO / MHA-MAPPO learn from there what
F-ORCA cannot do (yield to crossing ships and re-form, hold the formation at the goal). The
critic is not pre-trained, so MHA-MAPPO and MAPPO start from the same actor and differ only
in their critic. ``pretrain=0`` trains from scratch.

DAgger (Ross et al., 2011): iteration k rolls out a mixture that follows the teacher with
probability beta_k = 0.5^k (per environment and step) and the current actor otherwise, labels
every visited observation with the teacher's command, and fits the actor's Gaussian mean to all
labels so far (mean squared error in the normalised action space, through the GRU on chunks
of ``seq_len`` steps).

The masked teachers below add an imitation loss during MAPPO on some states only. The
:class:`RestartTeacher` and :class:`ParkTeacher` read the senses too. The :class:`ShieldTeacher`
reads the world's true states, as the rewards and the training critic do; its labels shape the
actor in training only, and the actor still acts on its own features.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from ..core.senses import follower_senses
from ..core.straight_run import EMPTY_DISC, straight_run_gaps
from ..core.gym_env import unit_to_command
from ..policies.base import FollowerContext
from ..policies.mpc import MPCFollowerPolicy

TEACHERS = ("forca", "mpc")


def held_places(law: MPCFollowerPolicy, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What both teachers' masks start from: the MPC law's nominal command (E, F, 2), each
    follower's distance to its place (E, F) m, and whether each environment's leader holds
    station (E, 1) bool: slower than the law's ``moving_speed``, so that its places are fixed."""
    cmd, dist = law.nominal_command(s)
    lead_speed = np.hypot(s.leader_nu[:, 0], s.leader_nu[:, 1])
    return cmd, dist, (lead_speed < float(law.pk.moving_speed))[:, None]


class RestartTeacher:
    """Labels for the states where a follower stands still out of its place while the leader is stopped.

    A follower that stops beside or behind a fixed place has no way back but a loop (the hull
    cannot go astern and turns on a ~20 m circle), and the learned followers do not find it: their
    speed mean sits below the action box there, so every sample is the same clipped stop and PPO
    has nothing to compare (docs/followers.md, "Where the stopped followers are, and why they
    stay"). The labels come from the model-predictive follower
    (:class:`usv_formation.policies.mpc.MPCFollowerPolicy`), on the *stuck* states only: the
    leader slower than the MPC law's ``moving_speed`` (its place fixed), the follower slower than
    ``stuck_speed`` m/s and farther than ``max_error`` (d_e^2) from its place.

    - ``label="law"``: its nominal law alone
      (:meth:`~usv_formation.policies.mpc.MPCFollowerPolicy.nominal_command`: turn to the place,
      or run on at ``clear_speed`` while it lies inside the turning circle, then turn), which
      makes that loop and sees nothing in its way.
    - ``label="mpc"``: its whole plan, with the fellows at their shared states (and its give-way
      rule) and the obstacles as the discs of the present scan, at rest: a planner fresh at each
      call, for the environments with a stuck follower only, because its scan tracker needs every
      scan of an episode and costs a Python loop per vessel (too slow to run beside training).

    With ``until_formed``, a follower once stuck stays labelled on the whole way back (until it is
    within ``max_error`` again, the leader moves on, or the episode ends): the stop alone says only
    *go*, and the loop that follows is where a restarted follower meets its parked fellows.

    It reads the same senses as the MPC (own and leader odometry, the fellows' shared states, the
    own scan, the offsets), nothing a ``follower_node`` lacks; MAPPO adds ``restart_coef`` x
    :func:`~usv_formation.learn.ppo_losses.masked_imitation_loss` on these labels to the actor's
    loss (ours, not the paper's)."""

    LABELS = ("law", "mpc")
    #: MAPPO's update statistics: the loss, and the share of the follower states labelled
    stat_names = ("restart_loss", "stuck_fraction")
    dim_weights = None  # both action components weigh 1

    def __init__(self, world, stuck_speed: float = 0.3, max_error: float = 2.0,
                 rudder_limit: float | None = None, speed_limit: float | None = None, label: str = "law",
                 until_formed: bool = False):
        if label not in self.LABELS:
            raise ValueError(f"parameter 'label' must be one of {list(self.LABELS)}, got {label!r}")
        self.label = label
        self.ctx = FollowerContext.from_world(world)
        self.law = MPCFollowerPolicy(self.ctx, world.n_envs)
        self.stuck_speed, self.max_error = float(stuck_speed), float(max_error)
        self.rudder_limit, self.speed_limit = rudder_limit, speed_limit
        self.until_formed = bool(until_formed)
        self.active = np.zeros((world.n_envs, self.ctx.n_followers), dtype=bool)  # on the way back (until_formed)

    def labels(self, world, new_episode: np.ndarray | None = None, obs=None) -> tuple[np.ndarray, np.ndarray]:
        """``(stuck, label)``: (E, F) bool, and the teacher's command in the unit action box (E, F, 2)
        (meaningful where ``stuck``). ``new_episode`` (E,) bool: the environments whose episode
        has just begun (with ``until_formed``, their followers are no longer on a way back).
        ``obs`` is not read (the MPC labels from the senses); :class:`ParkTeacher` needs it."""
        s = follower_senses(world)
        cmd, dist, leader_held = held_places(self.law, s)
        own_speed = np.hypot(s.nu[..., 0], s.nu[..., 1])
        held = leader_held & (dist > self.max_error)
        stuck = held & (own_speed < self.stuck_speed)
        if self.until_formed:
            if new_episode is not None:
                self.active[np.asarray(new_episode, dtype=bool)] = False
            self.active = (self.active | stuck) & held
            stuck = self.active.copy()
        rows = np.flatnonzero(stuck.any(axis=1))
        if self.label == "mpc" and rows.size:
            sub = replace(s, t=s.t[rows], eta=s.eta[rows], nu=s.nu[rows], rudder=s.rudder[rows], ranges=s.ranges[rows],
                          leader_eta=s.leader_eta[rows], leader_nu=s.leader_nu[rows],
                          fellow_eta=s.fellow_eta[rows], fellow_nu=s.fellow_nu[rows])
            cmd = cmd.copy()
            cmd[rows] = MPCFollowerPolicy(self.ctx, rows.size).act(sub)
        return stuck, command_to_unit(cmd, self.rudder_limit, self.speed_limit).astype(np.float32)


class ParkTeacher:
    """Labels from a trained follower model on the park: the states where the leader holds station
    (slower than the MPC law's ``moving_speed``, so that its place is fixed) and a follower is within
    ``radius`` m of its place (the last approach and the stop itself).

    Why: the models trained on the motion features (``lidar_orca_motion_fellows``) fail fewer
    random-arena episodes but stop 1.4-1.6 m short of their places in gatherings, where a model of
    the 36 features parks (docs/followers.md, "A critic that sees the circles' motion"). Eq. 18 pays
    little for the last metre and the loop back into a place costs -10 a step, so PPO alone does not
    find the park again; a model that has the skill labels it. The teacher runs its own actor
    (:class:`usv_formation.policies.checkpoints.FollowerActorNet`, its deterministic mean, its own GRU
    state stepped on every step and reset with each episode) on its own features, which must be the
    student's or their first 36 (``lidar_orca``, the prefix of every feature set). It reads only the
    follower's own observation, as any policy does; the mask reads the leader's speed and the
    follower's distance to its place, as :class:`RestartTeacher`'s does. ``model="law"`` labels with
    the MPC's nominal law instead (:class:`RestartTeacher`'s ``law``: turn to the place, or run on
    while it lies inside the turning circle, then turn), a teacher that needs no trained model and
    sees nothing in its way. With ``clearance`` > 0 only the states whose nearest lidar return is at
    least that far are labelled: the evasions near obstacles stay the student's own. MAPPO adds
    ``park_teacher_coef`` x :func:`~usv_formation.learn.ppo_losses.masked_imitation_loss` on these
    labels to the actor's loss (ours, not the paper's)."""

    LAW = "law"
    stat_names = ("park_teacher_loss", "park_teacher_fraction")  # as RestartTeacher's
    dim_weights = None

    def __init__(self, world, model, student_features: str, radius: float = 10.0,
                 rudder_limit: float | None = None, speed_limit: float | None = None, clearance: float = 0.0):
        from ..core.observations import FOLLOWER_OBS, follower_feature_size
        from ..policies.checkpoints import FollowerActorNet

        if not (np.isfinite(radius) and radius > 0.0):
            raise ValueError(f"parameter 'radius' must be a finite number > 0 m, got {radius!r}")
        if not (np.isfinite(clearance) and clearance >= 0.0):
            raise ValueError(f"parameter 'clearance' must be a finite number >= 0 m, got {clearance!r}")
        self.ctx = FollowerContext.from_world(world)
        self.law = MPCFollowerPolicy(self.ctx, world.n_envs)  # held_places: the distance to the place, the leader held
        self.radius, self.clearance = float(radius), float(clearance)
        self.net = None
        if str(model) == self.LAW:
            if rudder_limit is None or speed_limit is None:
                raise ValueError("ParkTeacher with model='law' needs rudder_limit and speed_limit (its unit box)")
            self.rudder_limit, self.speed_limit = float(rudder_limit), float(speed_limit)
            return
        self.net = FollowerActorNet(model, world.n_envs, self.ctx.n_followers)
        if self.net.features == student_features:
            self.n_cols = follower_feature_size(student_features)
        elif self.net.features == "lidar_orca":
            self.n_cols = FOLLOWER_OBS
        else:
            raise ValueError(f"park teacher {model}: its features {self.net.features!r} are neither the student's "
                             f"({student_features!r}) nor 'lidar_orca'")

    def labels(self, world, new_episode: np.ndarray | None = None, obs=None) -> tuple[np.ndarray, np.ndarray]:
        """``(parking, label)``: (E, F) bool, and the teacher's action in the unit action box (E, F, 2)
        for the observations ``obs`` (E, F, n) of the present state of ``world`` (meaningful where
        ``parking``). Call it once a step, before the step: the teacher's GRU steps with it.
        ``new_episode`` (E,) bool: the environments whose episode has just begun."""
        s = follower_senses(world)
        cmd, dist, leader_held = held_places(self.law, s)
        if self.net is None:
            label = command_to_unit(cmd, self.rudder_limit, self.speed_limit)
        else:
            if obs is None:
                raise ValueError("ParkTeacher.labels needs the followers' observations 'obs'")
            if new_episode is not None:
                self.net.reset(np.asarray(new_episode, dtype=bool))
            label = self.net.act_unit(np.asarray(obs)[..., :self.n_cols])
        parking = leader_held & (dist < self.radius)
        if self.clearance > 0.0:
            parking &= s.ranges.min(axis=-1) >= self.clearance
        return parking, label.astype(np.float32)


class ShieldTeacher:
    """Speed labels from the true states where a follower's straight run would hit an obstacle circle soon.

    Why: the followers' largest loss is the hit under way. Five seconds before it the follower still
    holds its place at cruise speed; it slows in the last 4-5 s, too late for a hull with a 20 m
    turning circle, while slowing 10 s before would have cleared most of those circles
    (docs/followers.md, "The hits under way"). A speed shield with the true states, run over the
    shipped model, took four fifths of those hits away. The reward's collision-course cost did
    not teach it (the actor can only infer that cost), and neither did an actor given the true
    states as inputs, with PPO alone. This teacher says it directly, as a label, on the states
    where it matters.

    A follower is *threatened* when a straight run along its heading at its present speed over
    ground brings its hull within ``margin`` m of an obstacle circle's rim inside ``horizon`` s, the
    circles run on at their velocities. The label there is a speed from ``speeds``, for the same
    straight run and with the other vessels (leader and fellows, run on at their velocities)
    counted too. It is the speed closest to the present one among those that keep every gap of
    ``margin`` m or more (the lower one on a tie), and where none does, the one with the widest
    gap. Only the speed is labelled: :attr:`dim_weights` gives the rudder no weight in the loss.

    It reads the world's true states, as the rewards and the training critic may. The labels
    shape the actor in training only; the actor itself still acts on its 36 features, and nothing
    of this reaches a node. MAPPO adds ``shield_teacher_coef`` x
    :func:`~usv_formation.learn.ppo_losses.masked_imitation_loss` on these labels to the actor's
    loss (ours, not the paper's)."""

    dim_weights = (0.0, 1.0)  # rudder, speed in the unit action box
    stat_names = ("shield_teacher_loss", "shield_teacher_fraction")  # as RestartTeacher's

    def __init__(self, world, horizon: float = 5.0, margin: float = 1.0, speeds=(0.0, 1.0, 2.0, 3.0, 4.0, 5.0),
                 dt: float = 0.5, speed_limit: float | None = None):
        if not (np.isfinite(horizon) and horizon > 0.0):
            raise ValueError(f"parameter 'horizon' must be a finite number > 0 s, got {horizon!r}")
        if not (np.isfinite(margin) and margin >= 0.0):
            raise ValueError(f"parameter 'margin' must be a finite number >= 0 m, got {margin!r}")
        self.speed_limit = float(world.max_speed if speed_limit is None else speed_limit)
        self.speeds = np.asarray(speeds, dtype=float)
        if self.speeds.ndim != 1 or not self.speeds.size or np.any((self.speeds < 0) | (self.speeds > self.speed_limit)):
            raise ValueError(f"parameter 'speeds' must be speeds in [0, {self.speed_limit:g}] m/s, got {speeds!r}")
        self.horizon, self.margin = float(horizon), float(margin)
        self.ts = np.arange(dt, self.horizon + 1e-9, dt)  # (K,)
        self.radius = float(world.fp.vessel_radius)

    def _gaps(self, world, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smallest rim gaps over the horizon of each follower's straight run at ``speeds`` (E, F, S):
        to the circles (E, F, S) and to the other vessels (E, F, S), m
        (:func:`~usv_formation.core.straight_run.straight_run_gaps`)."""
        eta = world.vessels.eta
        V = eta.shape[1]
        pos, psi = eta[:, 1:, :2], eta[:, 1:, 2]
        c = world.circles  # (E, C, 3); radius 0: an empty slot
        radii = np.where(c[..., 2] > 0, c[..., 2], EMPTY_DISC)
        circle_gap = straight_run_gaps(pos, psi, speeds, self.ts, c[:, None, :, :2], world.circle_vel[:, None],
                                       radii[:, None], self.radius)
        # the other vessels (leader and fellows) run on at their map-frame velocities; follower i is vessel i + 1
        others = np.array([[j for j in range(V) if j != i + 1] for i in range(V - 1)], dtype=int).reshape(V - 1, V - 1)
        vel = world.obs["velocity"]  # (E, V, 2) map frame
        vessel_gap = straight_run_gaps(pos, psi, speeds, self.ts, eta[:, others, :2], vel[:, others],
                                       np.full(others.shape, self.radius), self.radius)
        return circle_gap, vessel_gap

    def labels(self, world, new_episode: np.ndarray | None = None, obs=None) -> tuple[np.ndarray, np.ndarray]:
        """``(threatened, label)``: (E, F) bool, and the label in the unit action box (E, F, 2): the
        rudder 0 (weighed 0), the speed as chosen above (meaningful where ``threatened``).
        ``new_episode`` and ``obs`` are not read (the labels come from the present true state)."""
        E, F = world.vessels.eta.shape[0], world.vessels.eta.shape[1] - 1
        present = np.hypot(world.obs["velocity"][:, 1:, 0], world.obs["velocity"][:, 1:, 1])  # (E, F)
        now_circle, _ = self._gaps(world, present[..., None])
        threatened = now_circle[..., 0] < self.margin
        label = np.zeros((E, F, 2), dtype=np.float32)
        if threatened.any():
            cands = np.broadcast_to(self.speeds, (E, F, self.speeds.size))
            circle_gap, vessel_gap = self._gaps(world, cands)
            gap = np.minimum(circle_gap, vessel_gap)
            safe = gap >= self.margin
            # the safe speed nearest the present one (lower on a tie: speeds ascending, argmin takes the first)
            nearest = np.argmin(np.where(safe, np.abs(cands - present[..., None]), np.inf), axis=-1)
            widest = np.argmax(gap, axis=-1)
            pick = np.where(safe.any(axis=-1), nearest, widest)
            speed = self.speeds[pick]
            label[..., 1] = 2.0 * speed / self.speed_limit - 1.0
        return threatened, label


def command_to_unit(cmd: np.ndarray, rudder_limit: float, speed_limit: float) -> np.ndarray:
    """Inverse of ``unit_to_command``: [rudder rad, speed m/s] -> [-1, 1]^2."""
    cmd = np.asarray(cmd, dtype=float)
    return np.clip(np.stack([cmd[..., 0] / rudder_limit, 2.0 * cmd[..., 1] / speed_limit - 1.0], axis=-1), -1.0, 1.0)


def dagger(trainer, iterations: int = 4, steps_per_iteration: int = 256, epochs: int = 8,
           lr: float = 1e-3, progress: bool = True, teacher: str = "forca") -> list[float]:
    """Fit ``trainer.model.actor`` to ``teacher`` (one of :data:`TEACHERS`) on ``trainer.task``;
    returns the final MSE per iteration."""
    from tqdm import tqdm

    from ..policies import FOLLOWER_POLICIES

    if teacher not in TEACHERS:
        raise ValueError(f"parameter 'teacher' must be one of {list(TEACHERS)}, got {teacher!r}")
    task, actor, N, E = trainer.task, trainer.model.actor, trainer.N, trainer.cfg.n_envs
    L = trainer.cfg.seq_len
    # the policy of evaluate and follower_node, on the same senses
    expert = FOLLOWER_POLICIES.get(teacher)(FollowerContext.from_world(task.world), E)
    opt = torch.optim.Adam(actor.parameters(), lr=lr)
    rng = np.random.default_rng(trainer.cfg.seed + 7)
    data_obs, data_lab, data_start = [], [], []
    losses = []
    obs = task.reset()
    h = actor.initial_state(E * N)
    start = torch.ones(E)
    bar = tqdm(total=iterations * steps_per_iteration, unit="step", desc=f"DAgger from {teacher}", disable=not progress)
    for k in range(iterations):
        beta = 0.5**k
        ob, lab, st = [], [], []
        for _ in range(steps_per_iteration):
            label_cmd = expert.act(follower_senses(task.world))
            label = command_to_unit(label_cmd, task.rudder_limit, task.speed_limit).astype(np.float32)
            with torch.no_grad():
                a, h = actor.act_deterministic(torch.as_tensor(obs).view(E * N, -1), h, start.repeat_interleave(N))
            own = unit_to_command(a.numpy().reshape(E, N, 2), task.rudder_limit, task.speed_limit)
            follow = rng.random(E) < beta
            cmd = np.where(follow[:, None, None], label_cmd, own)
            ob.append(obs)
            lab.append(label)
            st.append(start.numpy().copy())
            obs, _, term, trunc, _ = task.step(cmd)
            if (term | trunc).any():  # the task reset these environments: so does the teacher's memory
                expert.reset(term | trunc)
            start = torch.as_tensor((term | trunc).astype(np.float32))
            bar.update(1)
        data_obs.append(np.stack(ob))
        data_lab.append(np.stack(lab))
        data_start.append(np.stack(st))
        O = torch.as_tensor(np.concatenate(data_obs))  # (T, E, N, D)
        Y = torch.as_tensor(np.concatenate(data_lab))
        S = torch.as_tensor(np.concatenate(data_start))
        T = (O.shape[0] // L) * L
        # chunks of L steps: (L, n_chunks * E * N, ...), memory starts at zero at each chunk
        O = O[:T].reshape(T // L, L, E * N, -1).transpose(0, 1).reshape(L, -1, O.shape[-1])
        Y = Y[:T].reshape(T // L, L, E * N, 2).transpose(0, 1).reshape(L, -1, 2)
        S = S[:T].repeat_interleave(N, dim=1).reshape(T // L, L, E * N).transpose(0, 1).reshape(L, -1)
        S[0] = 1.0
        n = O.shape[1]
        for _ in range(epochs):
            for mb in torch.randperm(n).chunk(max(1, n // 512)):
                hh = actor.initial_state(mb.numel())
                loss = 0.0
                for t in range(L):
                    dist, hh = actor.step(O[t, mb], hh, S[t, mb])
                    loss = loss + (dist.mean - Y[t, mb]).pow(2).mean()
                loss = loss / L
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(actor.parameters(), 1.0)
                opt.step()
        losses.append(float(loss.item()))
        bar.set_postfix(mse=f"{losses[-1]:.4f}", beta=f"{beta:.2f}")
    bar.close()
    trainer.obs = torch.as_tensor(task.reset())
    trainer.h = actor.initial_state(E * N)
    trainer.start = torch.ones(E)
    return losses
