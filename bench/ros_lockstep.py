"""Lockstep throughput over ROS 2: our ``sim_node`` + agents against a bare rclpy lockstep.

    .venv/bin/python bench/ros_lockstep.py [--repeats 3] [--rounds 2000] [--steps 1500]
        [--executors single events] [--layouts procs one] [--ours-executor events|single]
        [--topologies bare ours] [--no-ours] [--json out/ros_lockstep.json]

*Bare* (``bench/bare_lockstep_agents.py``): a sim process publishes, per round and per vessel,
a 24-range ``LaserScan`` and an ``Odometry`` stamped with the round's time and waits until all
7 agents (leader + 6 followers) answered with a ``JointState`` of that stamp. Agents run as 7
processes (``procs``) or as 7 nodes in one process (``one``), with rclpy's
SingleThreadedExecutor (``single``) or ``rclpy.experimental.EventsExecutor`` (``events``).
Nothing but transport and executor: the floor under any lockstep sim in rclpy.
``--topologies bare ours`` also runs the bare lockstep on ours' topics (``leader/goal`` to the
leader, ``leader/odom`` to every follower: 21 deliveries a round against 14), reported as
``bare <executor>/<layout>/ours-topology`` with ours' ratio to it beside the plain one: the part
of the gap that is the topic design rather than our nodes' work.

*Ours*: ``sim_node`` (``mode:=lockstep``, scenario ``six_dynamic``: 6 followers, 5 target
ships), ``leader_node`` (LOS) and 6 ``follower_node`` (F-ORCA) processes, as a user would
start them; steps/s from the sim's ``sim/status`` (JSON ``total_steps``), received by an
observer node in this process, between the first status at or after the ``--warmup``-th step and
the last one, timed by their DDS source timestamps (when the sim published them, as the bare sim
times its own rounds). The observer keeps only the latest status (keep-last 1) and looks at it
twice a second (``--observer sparse``, the default), so that its own Python does not load the two
cores that the measured processes share; ``--observer every`` takes every status as it arrives
(the way before this option, for comparison). Either way the sim has the
observer as one reader of ``sim/status`` more than the bare sim has readers. Our
nodes run on the EventsExecutor (``usv_formation.ros.node_common.make_executor``);
``--ours-executor single`` starts them with ``USV_ROS_EXECUTOR=single`` (rclpy's
SingleThreadedExecutor) instead. The ratio is taken against bare ``procs`` with the same
executor, in the same repeat. Episodes that end (collision, success, the scenario's 150 s)
restart inside the sim (a new World, which the rate includes); ``max_steps`` ends the run.

CPU: user + system seconds of every process from ``/proc`` (all its threads, DDS's included),
between the warm-up and the end of the timed part, divided by the steps (rounds) in between:
``cpu_ms_per_step`` per process for ours, ``cpu_ms_per_round`` per process for bare (the bare
sim prints ``TIMED`` when its timed rounds begin).

Repeats alternate between the configurations (bare per executor and layout, then ours) so
that load from other processes on the machine spreads over all of them; medians are reported.

Every process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_DOMAIN_ID``
``--domain`` (default 91), in its own process group, ended in a ``finally`` block.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402
from _ros_procs import (  # noqa: E402
    BENCH,
    REPO,
    ProcessGroup,
    exit_on_sigterm,
    events_executor_available,
    machine_info,
    median,
    ros_env,
    spread,
)

N_VESSELS = 7


def bare_key(executor: str, layout: str, topology: str = "bare") -> str:
    """``summary`` key part of a bare configuration: ``events/procs`` as before for the plain
    topology, ``events/procs/ours-topology`` for ours' topics."""
    return f"{executor}/{layout}" + ("/ours-topology" if topology == "ours" else "")


def run_bare(env, log_dir: Path, executor: str, layout: str, rounds: int, warmup: int, tag: str,
             topology: str = "bare") -> dict:
    agents = BENCH / "bare_lockstep_agents.py"
    topo = ("--topology", topology)
    with ProcessGroup(env, log_dir) as pg:
        if layout == "procs":
            for i in range(N_VESSELS):
                pg.start_py(f"{tag}_agent{i}", str(agents), "agents", "--ids", str(i), "--executor", executor, *topo)
        else:
            pg.start_py(f"{tag}_agents", str(agents), "agents", "--ids", *map(str, range(N_VESSELS)),
                        "--executor", executor, *topo)
        sim = pg.start_py(f"{tag}_sim", str(agents), "sim", "--vessels", str(N_VESSELS), "--rounds", str(rounds),
                          "--warmup", str(warmup), "--executor", executor, *topo)
        deadline = time.monotonic() + rounds / 20 + 120
        cpu_at_timed = None
        while sim.poll() is None:
            cpu = dict(pg.cpu_snapshot())
            if cpu_at_timed is None and "TIMED" in pg.log(f"{tag}_sim"):
                cpu_at_timed = cpu
            if time.monotonic() > deadline:
                return {"error": "bare sim did not finish", "log": pg.log(f"{tag}_sim")[-2000:]}
            time.sleep(0.1)
        out = pg.log(f"{tag}_sim")
        cpu = dict(pg.cpu)
    for line in out.splitlines():
        if line.startswith("RESULT "):
            res = json.loads(line[7:])
            n = max(1, res.get("rounds", 1))
            # CPU per timed round and process (from the TIMED line on; sampled every 0.1 s, so a
            # few ms of the warm-up or the end may be in it)
            base = cpu_at_timed or {}
            per = {name[len(tag) + 1:]: round((c - base.get(name, 0.0)) * 1e3 / n, 3) for name, c in cpu.items()}
            res["cpu_ms_per_round"] = per
            res["cpu_ms_per_round_total"] = round(sum(per.values()), 3)
            res["cpu_from_start"] = cpu_at_timed is None
            return res
    return {"error": f"no RESULT from the bare sim (rc {sim.returncode})", "log": out[-2000:]}


class StatusObserver:
    """A node in this process that records (publish time, total_steps) of the ``sim/status`` samples it
    takes: every one (``every``) or the latest at each look (``sparse``: keep-last 1, taken only when
    :meth:`spin_for` looks; the time is the sample's DDS source timestamp either way, so a sample
    that waited in the queue is still timed when the sim sent it)."""

    def __init__(self, ns: str, domain_env: dict, mode: str = "sparse"):
        import os

        os.environ.update({k: domain_env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")})
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("bench_status_observer", namespace=ns, context=self.ctx)
        if mode not in ("sparse", "every"):
            raise ValueError(f"observer mode {mode!r}: 'sparse' or 'every'")
        self.mode = mode
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if mode == "sparse" else 50,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
        self.samples: list[tuple[float, int]] = []
        self.last: dict | None = None
        self.node.create_subscription(String, "sim/status", self._cb, qos)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def _cb(self, msg, info) -> None:
        st = json.loads(msg.data)
        self.samples.append((info["source_timestamp"] * 1e-9, int(st["total_steps"])))
        self.last = st

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        if self.mode == "sparse":  # sleep, then take the one sample kept (if any)
            time.sleep(seconds)
            self.ex.spin_once(timeout_sec=0.0)
            return
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=max(0.0, min(0.1, end - time.monotonic())))

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.ctx)


def run_ours(env, log_dir: Path, steps: int, warmup: int, scenario: str, tag: str, ns: str,
             observer: StatusObserver, profile_dir: Path | None = None, executor: str = "events",
             py_spy: str | None = None) -> dict:
    observer.samples.clear()
    observer.last = None
    ns_args = ["-r", f"__ns:={ns}"]
    env = dict(env, USV_ROS_EXECUTOR=executor)  # the nodes' own executor choice (node_common.make_executor)

    def mod(name: str) -> list[str]:
        return ["-m", name]
    sim_cmd = [*mod("usv_formation.ros.sim_node"), "--ros-args", *ns_args, "-p", f"scenario:={scenario}",
               "-p", "mode:=lockstep", "-p", f"max_steps:={steps}"]
    if profile_dir is not None:
        sim_cmd = ["-m", "cProfile", "-o", str(profile_dir / f"{tag}_sim.prof"), *sim_cmd]
    with ProcessGroup(env, log_dir) as pg:
        pg.start_py(f"{tag}_leader", *mod("usv_formation.ros.leader_node"), "--ros-args", *ns_args,
                    "-p", f"scenario:={scenario}", "-p", "policy:=los")
        for i in range(1, 7):
            pg.start_py(f"{tag}_follower{i}", *mod("usv_formation.ros.follower_node"), "--ros-args", *ns_args,
                        "-p", f"follower_id:={i}", "-p", f"scenario:={scenario}", "-p", "policy:=forca")
        if py_spy:
            sim = pg.start(f"{tag}_sim", [py_spy, "record", "--format", "raw", "--rate", "250", "--nonblocking",
                                          "-o", str(log_dir / f"{tag}_sim.pyspy.txt"), "--", sys.executable, *sim_cmd])
        else:
            sim = pg.start_py(f"{tag}_sim", *sim_cmd)
        deadline = time.monotonic() + steps / 10 + 180
        cpu_at_warmup = None
        own_at_warmup = own_at_end = None  # this process's CPU (the observer and the polling)
        while sim.poll() is None and time.monotonic() < deadline:
            observer.spin_for(0.5)
            cpu = dict(pg.cpu_snapshot())
            if cpu_at_warmup is None and observer.samples and observer.samples[-1][1] >= warmup:
                cpu_at_warmup = (observer.samples[-1][1], cpu)
                own_at_warmup = time.process_time()
            dead = [n for n, p in pg.procs if p is not sim and p.poll() is not None]
            if dead:
                return {"error": f"{dead} exited early", "log": pg.log(dead[0])[-2000:]}
        own_at_end = time.process_time()
        observer.spin_for(1.0)  # the sim lingers for its latched last status
        rc = sim.poll()
        sim_log = pg.log(f"{tag}_sim")
    s = observer.samples
    timed = [i for i, (_, k) in enumerate(s) if k >= warmup]
    if rc is None or len(timed) < 2 or s[-1][1] - s[timed[0]][1] < 10:
        return {"error": f"sim rc {rc}, {len(s)} status samples ({len(timed)} after the warm-up)",
                "log": sim_log[-2000:]}
    # first sample at or after the warm-up step, last sample
    i0 = timed[0]
    (t0, k0), (t1, k1) = s[i0], s[-1]
    last = observer.last or {}
    cpu_ms_per_step = {}
    if cpu_at_warmup is not None and k1 > cpu_at_warmup[0]:
        for name, c in pg.cpu.items():
            c0 = cpu_at_warmup[1].get(name)
            if c0 is not None:
                cpu_ms_per_step[name.split("_", 2)[-1]] = round((c - c0) * 1e3 / (k1 - cpu_at_warmup[0]), 3)
    misses = last.get("misses", {})
    observer_ms = (None if own_at_warmup is None or cpu_at_warmup is None or k1 <= cpu_at_warmup[0]
                   else round((own_at_end - own_at_warmup) * 1e3 / (k1 - cpu_at_warmup[0]), 3))
    return {"steps": k1 - k0, "seconds": t1 - t0, "steps_per_s": (k1 - k0) / (t1 - t0), "total_steps": k1,
            "misses": sum(misses.values()) if isinstance(misses, dict) else misses, "misses_by_vessel": misses,
            "stale": last.get("stale"), "rejected": last.get("rejected"), "episode": last.get("episode"),
            "step_ms_last": last.get("step_ms"), "sim_rc": rc, "executor": executor,
            "cpu_ms_per_step": cpu_ms_per_step, "cpu_ms_per_step_total": round(sum(cpu_ms_per_step.values()), 3),
            "observer_cpu_ms_per_step": observer_ms, "observer": observer.mode,
            "episode_ends": [ln.split("]: ", 1)[-1] for ln in sim_log.splitlines() if "episode" in ln and "ended" in ln]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2000, help="timed bare rounds per run")
    ap.add_argument("--steps", type=int, default=1500, help="max_steps of our sim per run (incl. warm-up)")
    ap.add_argument("--warmup", type=int, default=100, help="rounds/steps before timing starts")
    ap.add_argument("--executors", nargs="+", default=["single", "events"], choices=["single", "events"])
    ap.add_argument("--layouts", nargs="+", default=["procs", "one"], choices=["procs", "one"])
    ap.add_argument("--topologies", nargs="+", default=["bare"], choices=["bare", "ours"],
                    help="the bare lockstep's topics: bare (scan + odom per vessel) and/or ours (plus leader/goal, "
                         "and leader/odom to every follower: our nodes' topic design with a trivial answer)")
    ap.add_argument("--scenario", default="six_dynamic")
    ap.add_argument("--no-ours", action="store_true", help="bare transport only")
    ap.add_argument("--ours-executor", choices=["single", "events"], default="events",
                    help="our nodes' executor (USV_ROS_EXECUTOR): 'events' (theirs by default) or 'single'")
    ap.add_argument("--no-bare", action="store_true", help="ours only")
    ap.add_argument("--observer", choices=["sparse", "every"], default="sparse",
                    help="how this process watches our sim/status: the latest twice a second (sparse) or "
                         "every sample (every, the way before)")
    ap.add_argument("--profile", action="store_true", help="run our sim under cProfile (prof files in the log dir)")
    ap.add_argument("--py-spy", action="store_true",
                    help="sample our sim with py-spy (collapsed stacks in the log dir; pip install py-spy)")
    ap.add_argument("--domain", type=int, default=91, help="ROS_DOMAIN_ID for every process of this run")
    ap.add_argument("--log-dir", default=None, help="where process logs go (default: a temp dir)")
    ap.add_argument("--json", default=None, help="write all results here")
    args = ap.parse_args(argv)
    exit_on_sigterm()

    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="ros_lockstep_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    env = ros_env(args.domain, log_dir)
    execs = [e for e in args.executors if e != "events" or events_executor_available()]
    if len(execs) < len(args.executors):
        print("rclpy.experimental.EventsExecutor not available: skipped")
    configs = [] if args.no_bare else [(e, lay, t) for e in execs for lay in args.layouts for t in args.topologies]
    results: dict = {"machine": machine_info(), "args": vars(args),
                     "bare": {bare_key(e, lay, t): [] for e, lay, t in configs}, "ours": [], "ratio": [],
                     "ratio_ours_topology": []}
    print(f"ROS_DOMAIN_ID={args.domain}, LOCALHOST discovery; logs in {log_dir}", flush=True)
    observer = None if args.no_ours else StatusObserver("/bench_ours", env, args.observer)
    try:
        for r in range(args.repeats):
            for e, lay, t in configs:
                tag = f"r{r}_bare_{e}_{lay}" + ("_ours" if t == "ours" else "")
                res = run_bare(env, log_dir, e, lay, args.rounds, args.warmup, tag, t)
                results["bare"][bare_key(e, lay, t)].append(res)
                print(f"[repeat {r + 1}] bare {e:6s} {lay:5s}" + (" (ours' topics)" if t == "ours" else "") + ": "
                      + (f"{res['rounds_per_s']:7.1f} rounds/s  (round p50 {res['round_ms_p50']:.2f} ms, "
                         f"p99 {res['round_ms_p99']:.2f} ms, misses {res['misses']}); CPU ms/round "
                         f"{_cpu_line(res['cpu_ms_per_round'])}" if "error" not in res
                         else f"ERROR {res['error']}"), flush=True)
            if observer is not None:
                prof = log_dir if (args.profile and r == 0) else None
                res = run_ours(env, log_dir, args.steps, args.warmup, args.scenario, f"r{r}_ours", "/bench_ours",
                               observer, prof, args.ours_executor,
                               shutil.which("py-spy", path=str(Path(sys.executable).parent)) if args.py_spy else None)
                results["ours"].append(res)
                if "error" in res:
                    print(f"[repeat {r + 1}] ours: ERROR {res['error']}\n{res.get('log', '')}", flush=True)
                else:
                    ref = bare_key(args.ours_executor, "procs")
                    ratio = _ratio_to_latest(res, results["bare"].get(ref, []))
                    results["ratio"].append(ratio)
                    bare_t = results["bare"].get(bare_key(args.ours_executor, "procs", "ours"), [])
                    ratio_t = _ratio_to_latest(res, bare_t)
                    if bare_t:
                        results["ratio_ours_topology"].append(ratio_t)
                    print(f"[repeat {r + 1}] ours (sim_node + leader_node + 6 follower_node, {args.ours_executor}): "
                          f"{res['steps_per_s']:7.1f} steps/s over {res['steps']} steps, misses {res['misses']}, "
                          f"stale {res['stale']}" + (f"; ratio to bare {ref} {ratio:.2f}" if ratio else "")
                          + (f", to the same with ours' topics {ratio_t:.2f}" if ratio_t else "")
                          + f"; CPU ms/step {_cpu_line(res['cpu_ms_per_step'])}"
                          + f"; observer ({res['observer']}) {res['observer_cpu_ms_per_step']} ms/step", flush=True)
            save(results, args.json)  # partial results survive an interrupted run
    finally:
        if observer is not None:
            observer.close()

    summary = {}
    print("\nmedians over", args.repeats, "repeats (min..max):")
    for key, runs in results["bare"].items():
        xs = [x.get("rounds_per_s") for x in runs]
        summary[f"bare {key}"] = median(xs)
        summary[f"cpu_ms_per_round bare {key}"] = cpu = _median_cpu([x.get("cpu_ms_per_round") for x in runs])
        print(f"  bare {key:28s} {median(xs) or float('nan'):7.1f} rounds/s  ({spread(xs)}); CPU ms/round "
              f"{_cpu_line(cpu)}")
    if results["ours"]:
        xs = [x.get("steps_per_s") for x in results["ours"]]
        summary["ours"] = median(xs)
        summary["cpu_ms_per_step ours"] = cpu = _median_cpu([x.get("cpu_ms_per_step") for x in results["ours"]])
        summary["observer_cpu_ms_per_step"] = median([x.get("observer_cpu_ms_per_step") for x in results["ours"]])
        print(f"  ours ({args.ours_executor}){median(xs) or float('nan'):13.1f} steps/s   ({spread(xs)}); CPU ms/step "
              f"{_cpu_line(cpu)}")
        rs = [x for x in results["ratio"] if x is not None]
        if rs:
            summary[f"ratio_ours_to_bare_{args.ours_executor}_procs"] = median(rs)
            print(f"  ratio ours / bare {args.ours_executor}/procs (per repeat, median): {median(rs):.2f} "
                  f"({min(rs):.2f}..{max(rs):.2f})")
        rt = [x for x in results["ratio_ours_topology"] if x is not None]
        if rt:
            summary[f"ratio_ours_to_bare_{args.ours_executor}_procs_ours_topology"] = median(rt)
            print(f"  ratio ours / bare {args.ours_executor}/procs with ours' topics (per repeat, median): "
                  f"{median(rt):.2f} ({min(rt):.2f}..{max(rt):.2f})")
    results["summary"] = summary
    results["machine"]["loadavg_at_end"] = os.getloadavg()
    save(results, args.json)
    if args.json:
        print("wrote", args.json)
    return 0


def _median_cpu(runs: list) -> dict:
    """Per process, the median over the repeats of its CPU ms per step (round), and their total."""
    runs = [r for r in runs if r]
    out = {name: median([r.get(name) for r in runs]) for name in (runs[0] if runs else {})}
    if out:
        out["total"] = round(sum(v for v in out.values() if v is not None), 3)
    return out


def _cpu_line(cpu: dict) -> str:
    if not cpu:
        return "-"
    return ", ".join(f"{k} {v:.2f}" for k, v in cpu.items() if v is not None) + (
        "" if "total" in cpu else f"; total {sum(v for v in cpu.values() if v is not None):.2f}")


def _ratio_to_latest(ours: dict, bare_runs: list[dict]) -> float | None:
    """Ours' steps/s over the rounds/s of this repeat's bare run (the latest); None without one."""
    b = bare_runs[-1].get("rounds_per_s") if bare_runs else None
    return ours["steps_per_s"] / b if b else None


def save(results: dict, path: str | None) -> None:
    write_json(path, results, indent=2, say=False)


if __name__ == "__main__":
    sys.exit(main())
