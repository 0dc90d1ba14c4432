"""Run a scenario as separate ROS 2 processes and record it, the way ``ros2 launch`` would.

For machines without ``ros2 launch``: starts ``leader_node``, one ``follower_node`` per
follower and ``sim_node`` (lockstep, recording an MCAP bag, ending with the episode), each its
own process (and process group) on one DDS domain with discovery limited to this host (unless
the caller set ``ROS_AUTOMATIC_DISCOVERY_RANGE``), each writing to ``<out>/logs/<name>.log``.

It supervises them as launch does:

- a policy node (leader or follower) that exits gets one line (which node, its exit status,
  its log file) and the others keep running: the sim, in lockstep, stops waiting for it after
  ``dead_after_misses`` timeouts and counts a miss for every step it does not answer, so the
  gap shows in the bag's ``sim/status`` and in the report;
- with ``respawn=True`` such a node is started again (a new process with the same parameters,
  after ``respawn_delay_s``, like launch's ``respawn=True`` / ``respawn_delay``), as often as it
  dies; the run's facts count the respawns per node;
- SIGINT or SIGTERM to the launcher (Ctrl-C) sends SIGINT to every process at once, waits a
  grace period, then SIGTERM, then SIGKILL (a further Ctrl-C cuts the wait short), and raises
  :class:`RunInterrupted` (a ``KeyboardInterrupt``) carrying the run's facts, so the caller can
  report from the bag the sim closed and exit 130;
- the sim exiting with a non-zero status (or being killed), or the wall-clock limit passing,
  stops every process and raises :class:`LaunchError` with one line.

Every process it started is gone when :func:`record_ros_scenario` returns or raises.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..core.scenario import load_scenario

__all__ = ["LaunchError", "RunInterrupted", "Launcher", "describe_exit", "record_ros_scenario"]

POLL_S = 0.1  # how often the launcher looks at its processes (and at signals)
STOP_GRACE_S = 5.0  # after SIGINT: time to close bags and exit before SIGTERM
TERM_GRACE_S = 3.0  # after SIGTERM: before SIGKILL


class LaunchError(RuntimeError):
    """The run could not go on: the sim died, or the wall-clock limit passed (one line)."""


class RunInterrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM reached the launcher; every process has been stopped. ``run`` holds the
    facts of the run so far (as :func:`record_ros_scenario` returns them), ``signum`` the signal."""

    def __init__(self, run: dict, signum: int):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.run = run
        self.signum = signum


def describe_exit(returncode: int) -> str:
    """``'exit status 3'``, or ``'killed by SIGKILL (exit status -9)'`` for a signal."""
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"killed by {name} (exit status {returncode})"
    return f"exit status {returncode}"


def _domain_id() -> str:
    if os.environ.get("ROS_DOMAIN_ID"):
        return os.environ["ROS_DOMAIN_ID"]
    return str(1 + os.getpid() % 100)  # valid ids are 0..101; 0 is everybody's default


@dataclass
class Child:
    """One launched node: what it runs and what became of it."""

    name: str
    module: str
    params: dict
    log: Path
    respawn: bool = False
    proc: subprocess.Popen | None = None
    pids: list[int] = field(default_factory=list)
    exits: list[int] = field(default_factory=list)  # exit status of each process of it that ended by itself
    respawns: int = 0
    respawn_at: float | None = None  # monotonic time of a pending respawn
    _logfile: object = None

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class _Signals:
    """SIGINT/SIGTERM handlers that only record the signal (installed from the main thread only:
    elsewhere Python cannot, and the caller's own handling stays)."""

    def __init__(self):
        self.received: list[int] = []
        self._old: dict = {}

    def __call__(self, signum, frame):
        self.received.append(signum)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}


class Launcher:
    """Start nodes as their own process groups, watch them, respawn or report the dead, stop all."""

    def __init__(self, env: dict, logs: Path, *, echo=print, tag: str = "[ros-run]", respawn_delay_s: float = 1.0):
        self.env = env
        self.logs = logs
        self.echo = echo
        self.tag = tag
        self.respawn_delay_s = float(respawn_delay_s)
        self.children: list[Child] = []
        self.stopping = False
        self.signals: _Signals | None = None

    # ------------------------------------------------------------------ starting
    def start(self, name: str, module: str, params: dict, *, respawn: bool = False) -> Child:
        child = Child(name, module, dict(params), self.logs / f"{name}.log", respawn=respawn)
        self.children.append(child)
        self._spawn(child, first=True)
        return child

    def _spawn(self, child: Child, first: bool) -> None:
        args = [sys.executable, "-m", child.module, "--ros-args"]
        for k, v in child.params.items():
            args += ["-p", f"{k}:={v}"]
        if child._logfile is not None:
            child._logfile.close()
        # a respawned node appends to the same log, as launch keeps one log per node
        log = open(child.log, "w" if first else "a")
        if not first:
            log.write(f"\n--- {self.tag} respawn {child.respawns} of {child.name} ---\n")
            log.flush()
        child._logfile = log
        child.proc = subprocess.Popen(args, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        child.pids.append(child.proc.pid)
        what = "started" if first else f"respawned (respawn {child.respawns})"
        self.echo(f"{self.tag} {child.name} {what}, pid {child.proc.pid}")

    # ------------------------------------------------------------------ watching
    def check(self, exclude: Child | None = None) -> None:
        """Report nodes (other than ``exclude``) that exited since the last call, one line each,
        and start the respawns that are due."""
        now = time.monotonic()
        for c in self.children:
            if c is exclude or c.proc is None:
                continue
            if c.respawn_at is not None:
                if now >= c.respawn_at and not self.stopping:
                    c.respawn_at = None
                    c.respawns += 1
                    self._spawn(c, first=False)
                continue
            rc = c.proc.poll()
            if rc is None or len(c.exits) == len(c.pids):
                continue
            c.exits.append(rc)
            if c.respawn and not self.stopping:
                c.respawn_at = now + self.respawn_delay_s
                then = f"respawning it in {self.respawn_delay_s:g} s (respawn {c.respawns + 1})"
            else:
                then = "the other nodes keep running"
            self.echo(f"{self.tag} {c.name} died: {describe_exit(rc)}; {then}; log: {c.log}")

    # ------------------------------------------------------------------ stopping
    def stop_all(self) -> float:
        """SIGINT to every running process group at once; SIGTERM to those left after
        :data:`STOP_GRACE_S`, SIGKILL after :data:`TERM_GRACE_S` more (a further signal to the
        launcher moves on to the next step at once). Returns the seconds it took."""
        self.stopping = True
        t0 = time.monotonic()
        for c in self.children:
            c.respawn_at = None
        seen = len(self.signals.received) if self.signals else 0
        for sig, grace in ((signal.SIGINT, STOP_GRACE_S), (signal.SIGTERM, TERM_GRACE_S), (signal.SIGKILL, 5.0)):
            alive = [c for c in self.children if c.running]
            if not alive:
                break
            for c in alive:
                try:
                    os.killpg(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            while time.monotonic() < deadline and any(c.running for c in alive):
                if self.signals and len(self.signals.received) > seen:
                    seen = len(self.signals.received)
                    break  # impatient user: escalate now
                time.sleep(POLL_S / 2)
        for c in self.children:
            if c.proc is not None:
                try:
                    c.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL did not end it
                    self.echo(f"{self.tag} {c.name} (pid {c.proc.pid}) did not end after SIGKILL")
            if c._logfile is not None:
                c._logfile.close()
                c._logfile = None
        return time.monotonic() - t0


def record_ros_scenario(scenario: str, out_dir: str | Path, *, seed: int = 0, disturbance: str = "",
                        timeout_s: float = 600.0, echo=print, leader_policy: str = "gppo",
                        follower_policy: str = "mha_mappo", lockstep_timeout_s: float = 1.0,
                        respawn: bool = False, respawn_delay_s: float = 1.0, dead_after_misses: int | None = None,
                        tag: str = "[ros-run]", realtime_hz: float | None = None,
                        pace_hz: float | None = None) -> dict:
    """Run ``scenario`` as ROS processes, recording ``out_dir/bag``; reads nothing back.

    Returns the run's facts: ``seed``, ``disturbance``, ``bag``, ``wall_time_s``,
    ``controllers``, ``processes`` (node names), ``launch`` (``respawn``, and per node its
    ``pids``, ``exits`` (statuses of the processes that ended by themselves) and ``respawns``).
    Raises :class:`RunInterrupted` on SIGINT/SIGTERM and :class:`LaunchError` when the sim dies
    or ``timeout_s`` passes, both after every process has been stopped. ``dead_after_misses``
    (default: the sim's) is sim_node's parameter: consecutive misses after which a node is no
    longer waited for; a large value makes the sim keep stepping at ``lockstep_timeout_s`` while a
    respawned node starts. ``realtime_hz``: run the sim in real time at that many steps per second
    of wall time (sim_node ``mode:=realtime``) instead of lockstep. ``pace_hz``: lockstep at most
    that many steps per second of wall time (sim_node ``max_rate_hz``)."""
    if realtime_hz is not None and not (realtime_hz > 0 and realtime_hz < 1e4):
        raise ValueError(f"realtime_hz (--realtime-hz) = {realtime_hz}: must be a rate in (0, 10000) Hz")
    if pace_hz is not None and not (0 < pace_hz <= 1000):
        raise ValueError(f"pace_hz (--pace-hz) = {pace_hz}: must be a rate in (0, 1000] Hz")
    if pace_hz is not None and realtime_hz is not None:
        raise ValueError(f"pace_hz (--pace-hz) = {pace_hz} and realtime_hz (--realtime-hz) = {realtime_hz}: "
                         "choose one (paced lockstep or realtime)")
    if respawn_delay_s < 0:
        raise ValueError(f"respawn_delay_s (--respawn-delay) = {respawn_delay_s}: must be >= 0 s")
    if dead_after_misses is not None and dead_after_misses < 1:
        raise ValueError(f"dead_after_misses (--dead-after-misses) = {dead_after_misses}: must be an integer >= 1")
    sc = load_scenario(scenario)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "bag"
    if bag.exists():  # a rerun replaces its own previous recording
        import shutil

        shutil.rmtree(bag)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = _domain_id()
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("ROS_LOG_DIR", str(logs / "ros"))
    scen_arg = str(scenario)
    launcher = Launcher(env, logs, echo=echo, tag=tag, respawn_delay_s=respawn_delay_s)
    t0 = time.monotonic()

    def facts() -> dict:
        return {"seed": seed, "disturbance": disturbance or sc.disturbance, "bag": str(bag),
                "wall_time_s": time.monotonic() - t0,
                "controllers": {"leader": f"leader_node policy:={leader_policy}",
                                "followers": f"follower_node policy:={follower_policy}"},
                "processes": [c.name for c in launcher.children],
                "launch": {"respawn": respawn,
                           "nodes": {c.name: {"pids": list(c.pids), "exits": list(c.exits), "respawns": c.respawns,
                                              "returncode": None if c.proc is None else c.proc.returncode}
                                     for c in launcher.children}}}

    with _Signals() as signals:
        launcher.signals = signals
        failure = None
        try:
            echo(f"{tag} {sc.name}: sim_node, leader_node and {sc.n_followers} follower_node processes on "
                 f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} ({env['ROS_AUTOMATIC_DISCOVERY_RANGE']}); logs in {logs}"
                 + ("; policy nodes respawn" if respawn else ""))
            # the agents first, so that they are listening when the first observation goes out
            launcher.start("leader_node", "usv_formation.ros.leader_node",
                           {"scenario": scen_arg, "policy": leader_policy}, respawn=respawn)
            for i in range(1, sc.n_followers + 1):
                launcher.start(f"follower_node_{i}", "usv_formation.ros.follower_node",
                               {"follower_id": i, "scenario": scen_arg, "policy": follower_policy}, respawn=respawn)
            sim_params = {"scenario": scen_arg, "seed": seed, "mode": "lockstep", "record": str(bag),
                          "stop_at_episode_end": "true", "lockstep_timeout_s": float(lockstep_timeout_s)}
            if disturbance:
                sim_params["disturbance"] = disturbance
            if dead_after_misses is not None:
                sim_params["dead_after_misses"] = int(dead_after_misses)
            if realtime_hz is not None:
                sim_params["mode"], sim_params["rate_hz"] = "realtime", float(realtime_hz)
            if pace_hz is not None:
                sim_params["max_rate_hz"] = float(pace_hz)
            sim = launcher.start("sim_node", "usv_formation.ros.sim_node", sim_params)
            while not signals.received:
                if sim.proc.poll() is not None:
                    break
                if time.monotonic() - t0 > timeout_s:
                    failure = (f"sim_node did not finish within {timeout_s:g} s of wall time; stopped every node "
                               f"(the bag so far: {bag}; logs: {logs})")
                    break
                launcher.check(exclude=sim)
                time.sleep(POLL_S)
            if sim.proc.poll() is None:
                # (after the sim's end the policy nodes may end too: that is no death to report)
                launcher.check(exclude=sim)
            if not signals.received and failure is None and sim.proc.returncode != 0:
                failure = (f"sim_node died: {describe_exit(sim.proc.returncode)}; the run cannot go on, "
                           f"stopped every node; log: {sim.log}")
        finally:
            if signals.received:
                echo(f"{tag} {signal.Signals(signals.received[0]).name}: stopping every node")
            took = launcher.stop_all()
            if signals.received:
                echo(f"{tag} stopped {len(launcher.children)} nodes in {took:.1f} s; bag: {bag}")
        if signals.received:
            raise RunInterrupted(facts(), signals.received[0])
    if failure is not None:
        raise LaunchError(failure)
    return facts()
