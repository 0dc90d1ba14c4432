"""Real-time mode over ROS 2: missed steps and step-period jitter of ``sim_node`` at 10 Hz.

    .venv/bin/python bench/ros_realtime.py [--minutes 10] [--rate-hz 10] [--control-period 0.1]
        [--cpu-hogs 1] [--json out/ros_realtime.json]

Starts ``leader_node``, 6 ``follower_node`` processes and ``sim_node`` (``mode:=realtime``,
``rate_hz``) on a scenario written to a temp dir: ``params/scenarios/six_dynamic.yaml``
(6 followers in a hexagon, 5 target ships) plus 10 circles (5 static, 5 moving), with
``duration`` long enough for the run (at least 700 s of sim time) and the goal far enough
(~cruise speed x run time) that the leader does not arrive: one long episode, no early stop.
The target ships are moved to lanes beside the formation's path (the shipped tracks cross the
path, and a collision would restart the episode every ~45 s); they and the circles stay within
lidar range of the outer followers so the sensing load is real.

``--control-period 0.1`` (default) makes 10 Hz real time (sim time = wall time, 10 simulated
minutes = 10 wall minutes); with the shipped 0.5 s the sim runs ``rate_hz x 0.5`` = 5x faster
than real time (the project's default) and each tick integrates 10 physics sub-steps instead of 2.

A separate observer process (``observe`` role of this file) subscribes to ``/clock`` and
``sim/status`` and records their arrival times; from them: the step-period (inter-arrival)
p50/p99/max and its deviation from 1/rate, ticks later than 1.5 periods, steps done vs. wall
time x rate (a timer that fell behind more than a period skips ticks), the sim's own per-step
compute time (``step_ms``), and the sim's ``misses`` (vessel-ticks with no fresh command since
the previous tick), counted after a ``--warmup-s`` start (discovery) and in total. Runs the
whole ``--minutes``; intermediate progress is printed every ``--progress-s``.

``--cpu-hogs N`` starts N CPU-bound processes (``python -c "while True: pass"``) beside the
nodes before they start, and ends them (by their process groups) with the rest: the
"under load" case. Every node runs on its default executor (the EventsExecutor;
``--executor single`` sets ``USV_ROS_EXECUTOR=single`` for all of them).

Every process: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, ``ROS_DOMAIN_ID`` ``--domain``
(default 85), its own process group, ended by its id in a ``finally`` block.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from _ros_procs import REPO, ProcessGroup, exit_on_sigterm, machine_info, ros_env  # noqa: E402


# ------------------------------------------------------------------------------ scenario
def write_scenario(path: Path, duration: float, control_period: float, run_s: float) -> Path:
    import yaml

    src = yaml.safe_load((REPO / "params/scenarios/six_dynamic.yaml").read_text())
    sc = src["/**"]["ros__parameters"]["scenario"]
    cruise = float(sc["leader"].get("cruise_speed", 4.0))
    goal_x = cruise * run_s * 1.15 + 300.0  # beyond reach within the run
    sc["name"] = "six_dynamic_rt_bench"
    sc["description"] = ("bench/ros_realtime.py: six_dynamic + 10 circles (5 static, 5 moving), target ships "
                         "in lanes beside the path, far goal")
    sc["duration"] = float(duration)
    sc["control_period"] = float(control_period)
    sc["leader"]["goal"] = [float(goal_x), 0.0]
    L = goal_x
    # static circles alternating +-55 m beside the path (outer followers are ~20 m off it)
    statics = []
    for j in range(5):
        statics += [float(150 + j * (L - 300) / 5), 55.0 * (1 if j % 2 == 0 else -1), 4.0]
    # moving circles travelling with the formation, +-45..60 m beside it, a little slower/faster
    moving = []
    for j in range(5):
        side = 1 if j % 2 else -1
        moving += [float(-40 + 30 * j), side * (45.0 + 4 * j), 3.0, float(cruise * (0.85 + 0.06 * j)), 0.0]
    sc["obstacles"] = {"circles": statics, "moving_circles": moving}
    ships = {}
    lanes = [70.0, -75.0, 85.0, -90.0, 100.0]
    for j, (name, spec) in enumerate(sorted(sc["target_ships"].items())):
        y = lanes[j]
        speed = float(cruise * (0.6 + 0.15 * j))
        ships[name] = {"length": spec["length"], "beam": spec["beam"], "speed": speed, "start_time": 0.0,
                       "waypoints": [float(-50 + 40 * j), y, float(goal_x + 500), y]}
    sc["target_ships"] = ships
    path.write_text(yaml.safe_dump(src, sort_keys=False))
    return path


# ------------------------------------------------------------------------------ observer
def observe(args) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    stop = {"flag": False}

    def on_sig(*_):
        stop["flag"] = True

    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, on_sig)
    signal.signal(signal.SIGTERM, on_sig)
    node = rclpy.create_node("bench_rt_observer", namespace=args.ns)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    clock_t, clock_v, status = [], [], []

    def on_clock(msg):
        clock_t.append(time.monotonic_ns())
        clock_v.append(msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def on_status(msg):
        st = json.loads(msg.data)
        status.append((time.monotonic_ns(), st.get("total_steps"), st.get("step_ms"),
                       sum(st.get("misses", {}).values()), st.get("episode"), st.get("outcome"), st.get("stale"),
                       len(st.get("misses", {}))))

    node.create_subscription(Clock, "/clock", on_clock, qos)
    node.create_subscription(String, "sim/status", on_status, qos)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    end = time.monotonic() + args.seconds
    try:
        while not stop["flag"] and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.1)
    finally:
        Path(args.out).write_text(json.dumps({"clock_t_ns": clock_t, "clock_ns": clock_v, "status": status}))
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# ------------------------------------------------------------------------------ analysis
def _q(xs, p):
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, int(p * len(s)))]


def analyse(data: dict, rate_hz: float, warmup_s: float, control_period: float) -> dict:
    t = data["clock_t_ns"]
    v = data["clock_ns"]
    st = data["status"]
    if len(t) < 10:
        return {"error": f"only {len(t)} /clock messages"}
    t0 = t[0]
    keep = [i for i in range(len(t)) if (t[i] - t0) / 1e9 >= warmup_s]
    period = 1.0 / rate_hz
    dts = [(t[i] - t[i - 1]) / 1e6 for i in keep[1:]]  # ms
    dev = [abs(d - period * 1e3) for d in dts]
    # sim-time gaps: each tick advances the clock by one control period (a reset adds one more)
    dv = [(v[i] - v[i - 1]) / 1e9 for i in keep[1:]]
    skipped_clock = sum(max(0, round(d / control_period) - 1) for d in dv)
    wall = (t[keep[-1]] - t[keep[0]]) / 1e9
    ticks = len(keep) - 1
    expected = wall * rate_hz
    st_keep = [s for s in st if (s[0] - t0) / 1e9 >= warmup_s]
    step_ms = [s[2] for s in st_keep if s[2] is not None]
    misses_total = st[-1][3] if st else None
    misses_after = (st_keep[-1][3] - st_keep[0][3]) if len(st_keep) > 1 else None
    episodes = sorted({s[4] for s in st if s[4] is not None})
    return {
        "clock_msgs": len(t), "wall_s_measured": wall, "ticks": ticks, "ticks_expected": expected,
        "ticks_short": expected - ticks, "sim_s_per_wall_s": ((v[keep[-1]] - v[keep[0]]) / 1e9) / wall if wall else None,
        "period_ms_p50": _q(dts, 0.5), "period_ms_p99": _q(dts, 0.99), "period_ms_p999": _q(dts, 0.999),
        "period_ms_min": min(dts), "period_ms_max": max(dts),
        "abs_dev_ms_p50": _q(dev, 0.5), "abs_dev_ms_p99": _q(dev, 0.99), "abs_dev_ms_max": max(dev),
        "late_ticks_gt_1_5_periods": sum(1 for d in dts if d > 1.5 * period * 1e3),
        "clock_gaps_skipped_steps": skipped_clock,
        "step_ms_p50": _q(step_ms, 0.5), "step_ms_p99": _q(step_ms, 0.99), "step_ms_max": max(step_ms) if step_ms else None,
        "sim_misses_total": misses_total, "sim_misses_after_warmup": misses_after,
        # vessel-ticks without a fresh command, as a share of all vessel-ticks after the warm-up
        "sim_missed_pct": (100.0 * misses_after / (ticks * st[-1][7])) if (misses_after is not None and ticks
                                                                           and len(st[-1]) > 7 and st[-1][7]) else None,
        "late_ticks_pct": 100.0 * sum(1 for d in dts if d > 1.5 * period * 1e3) / len(dts) if dts else None,
        "sim_stale_total": st[-1][6] if st else None,
        "episodes_seen": episodes, "last_outcome": st[-1][5] if st else None,
        "last_total_steps": st[-1][1] if st else None,
    }


def cpu_seconds(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


# ------------------------------------------------------------------------------ run
def run(args) -> int:
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="ros_realtime_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    env = dict(ros_env(args.domain, log_dir), USV_ROS_EXECUTOR=args.executor)
    run_s = args.minutes * 60.0
    sim_speed = args.rate_hz * args.control_period  # sim seconds per wall second
    duration = max(700.0, run_s * sim_speed + 100.0)
    scen = write_scenario(log_dir / "six_dynamic_rt_bench.yaml", duration, args.control_period, run_s * sim_speed)
    ns = args.ns
    ns_args = ["-r", f"__ns:={ns}"]
    obs_out = log_dir / "observer.json"
    print(f"ROS_DOMAIN_ID={args.domain}, LOCALHOST discovery; logs and scenario in {log_dir}\n"
          f"sim_node realtime at {args.rate_hz:g} Hz, control period {args.control_period:g} s "
          f"({sim_speed:g}x real time), scenario duration {duration:g} s, run {args.minutes:g} min", flush=True)
    result: dict = {"machine": machine_info(), "args": vars(args), "scenario": str(scen), "duration": duration}
    cpu: dict[str, float | None] = {}
    pg = ProcessGroup(env, log_dir)
    try:
        for j in range(args.cpu_hogs):  # CPU-bound neighbours, from before the nodes start to the end
            pg.start_py(f"cpu_hog{j}", "-c", "while True: pass")
        pg.start_py("leader", "-m", "usv_formation.ros.leader_node", "--ros-args", *ns_args, "-p", f"scenario:={scen}",
                    "-p", "policy:=los")
        for i in range(1, 7):
            pg.start_py(f"follower{i}", "-m", "usv_formation.ros.follower_node", "--ros-args", *ns_args,
                        "-p", f"follower_id:={i}", "-p", f"scenario:={scen}", "-p", "policy:=forca")
        observer = pg.start_py("observer", str(Path(__file__).resolve()), "observe", "--ns", ns,
                               "--seconds", str(run_s + args.warmup_s + 60), "--out", str(obs_out))
        time.sleep(args.settle_s)  # let the agents and the observer start (imports, discovery)
        sim_argv = ["-m", "usv_formation.ros.sim_node", "--ros-args", *ns_args, "-p", f"scenario:={scen}",
                    "-p", "mode:=realtime", "-p", f"rate_hz:={args.rate_hz}"]
        if args.profile:
            sim_argv = ["-m", "cProfile", "-o", str(log_dir / "sim_realtime.prof"), *sim_argv]
        sim = pg.start_py("sim", *sim_argv)
        t_start = time.monotonic()
        t_end = t_start + run_s + args.warmup_s
        next_report = t_start + args.progress_s
        while time.monotonic() < t_end:
            time.sleep(1.0)
            dead = [n for n, p in pg.procs if p.poll() is not None]
            if dead:
                result["error"] = f"{dead} exited early"
                print(f"ERROR: {dead} exited early; last log lines:\n" + pg.log(dead[0])[-1500:], flush=True)
                break
            if time.monotonic() >= next_report:
                next_report += args.progress_s
                print(f"  {time.monotonic() - t_start:6.0f} s  sim cpu {cpu_seconds(sim.pid) or 0:.0f} s", flush=True)
        for name, p in pg.procs:
            cpu[name] = cpu_seconds(p.pid)
        cpu["_wall_s"] = time.monotonic() - t_start
        # the observer writes its file on SIGINT; end it first, then the rest
        pg.stop(observer)
    finally:
        pg.stop_all()
    result["cpu_seconds"] = cpu
    sim_log = pg.log("sim")
    result["sim_log_tail"] = sim_log.splitlines()[-10:]
    if obs_out.exists():
        data = json.loads(obs_out.read_text())
        result.update(analyse(data, args.rate_hz, args.warmup_s, args.control_period))
    else:
        result.setdefault("error", "no observer output")
    result["loadavg_at_end"] = os.getloadavg()
    keys = ["ticks", "ticks_expected", "ticks_short", "sim_s_per_wall_s", "period_ms_p50", "period_ms_p99",
            "period_ms_p999", "period_ms_max", "abs_dev_ms_p99", "late_ticks_gt_1_5_periods", "clock_gaps_skipped_steps",
            "step_ms_p50", "step_ms_p99", "step_ms_max", "sim_misses_total", "sim_misses_after_warmup",
            "sim_missed_pct", "late_ticks_pct", "sim_stale_total", "episodes_seen", "last_outcome"]
    print("\nresults (after a %g s warm-up):" % args.warmup_s)
    for k in keys:
        val = result.get(k)
        print(f"  {k:28s} {val:.3f}" if isinstance(val, float) else f"  {k:28s} {val}")
    wall = cpu.get("_wall_s") or 1.0
    print("  cpu share per process (cpu s / wall s): " + ", ".join(
        f"{n} {c / wall:.2f}" for n, c in cpu.items() if n != "_wall_s" and c is not None))
    write_json(args.json, result, indent=2)
    return 1 if "error" in result else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="role")
    o = sub.add_parser("observe", help="(internal) the /clock and sim/status subscriber process")
    o.add_argument("--ns", default="/bench_rt")
    o.add_argument("--seconds", type=float, required=True)
    o.add_argument("--out", required=True)
    ap.add_argument("--minutes", type=float, default=10.0, help="wall minutes to run (after the warm-up)")
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--control-period", type=float, default=0.1,
                    help="scenario control period (s); 1/rate_hz = real time, 0.5 = the shipped scenarios")
    ap.add_argument("--warmup-s", type=float, default=10.0, help="seconds after the sim starts not counted")
    ap.add_argument("--settle-s", type=float, default=8.0, help="seconds between starting the agents and the sim")
    ap.add_argument("--progress-s", type=float, default=60.0)
    ap.add_argument("--profile", action="store_true", help="run the sim under cProfile (log dir)")
    ap.add_argument("--cpu-hogs", type=int, default=0, help="CPU-bound processes to run beside the nodes")
    ap.add_argument("--executor", choices=["events", "single"], default="events",
                    help="the nodes' executor (USV_ROS_EXECUTOR)")
    ap.add_argument("--ns", default="/bench_rt")
    ap.add_argument("--domain", type=int, default=85)
    ap.add_argument("--log-dir", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    exit_on_sigterm()
    if args.role == "observe":
        return observe(args)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
