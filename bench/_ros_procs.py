"""Process handling shared by the ROS benchmarks (``bench/ros_lockstep.py``, ``bench/ros_realtime.py``).

Every process is started in its own session (so its own process group) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the benchmark's own ``ROS_DOMAIN_ID``, and is
ended by its process group id (SIGINT, then SIGKILL) in a ``finally`` block: a benchmark
never leaves a node running, also when it fails or is interrupted.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent

#: executor names understood by the bare agents/sim (and by the project's nodes, where they take one)
EXECUTORS = ("single", "events")


def ros_env(domain_id: int, log_dir: Path) -> dict[str, str]:
    """Environment for a benchmark's processes: own domain, host-only discovery, own log folder."""
    if not 0 < domain_id <= 101:
        raise ValueError(f"ROS_DOMAIN_ID must be in 1..101, got {domain_id}")
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["ROS_LOG_DIR"] = str(log_dir / "ros_log")
    pp = env.get("PYTHONPATH", "")
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + pp if pp else "")
    return env


def events_executor_available() -> bool:
    try:
        from rclpy.experimental import EventsExecutor  # noqa: F401
    except Exception:  # noqa: BLE001 - any import problem means "not available"
        return False
    return True


def make_executor(name: str):
    """``single`` -> rclpy SingleThreadedExecutor, ``events`` -> rclpy.experimental.EventsExecutor."""
    if name == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    if name == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    raise ValueError(f"unknown executor {name!r}; choose from {EXECUTORS}")


class ProcessGroup:
    """Start processes each in its own process group; ``stop_all`` ends each group by its id."""

    def __init__(self, env: dict[str, str], log_dir: Path):
        self.env = env
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.cpu: dict[str, float] = {}  # last seen user+system CPU seconds per process name

    def cpu_snapshot(self) -> dict[str, float]:
        """Read each running process's CPU seconds from /proc (the last value stays after it exits)."""
        tck = os.sysconf("SC_CLK_TCK")
        for name, p in self.procs:
            try:
                fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
                if fields[0] != "Z":
                    self.cpu[name] = (int(fields[11]) + int(fields[12])) / tck
            except (OSError, IndexError, ValueError):
                pass
        return self.cpu

    def start(self, name: str, argv: list[str], stdout_file: bool = True) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "w") if stdout_file else subprocess.PIPE
        proc = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, cwd=str(REPO))
        if stdout_file:
            log.close()
        self.procs.append((name, proc))
        return proc

    def start_py(self, name: str, *args: str) -> subprocess.Popen:
        return self.start(name, [sys.executable, *args])

    def log(self, name: str) -> str:
        p = self.log_dir / f"{name}.log"
        return p.read_text(errors="replace") if p.exists() else ""

    @staticmethod
    def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int | None:
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)  # the group of this process only (start_new_session)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(timeout=5)
        else:
            # the leader exited; make sure nothing it started lingers in its group
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        return proc.returncode

    def stop_all(self) -> None:
        for _, proc in reversed(self.procs):
            self.stop(proc)
        self.procs.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop_all()
        return False


def exit_on_sigterm() -> None:
    """Turn SIGTERM (e.g. from ``timeout``) into SystemExit, so that ``finally`` blocks end the
    processes this benchmark started (Python's default SIGTERM action would skip them)."""

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)


def wait_for(predicate, timeout: float, interval: float = 0.1, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


def median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def spread(xs) -> str:
    xs = [x for x in xs if x is not None]
    if not xs:
        return "-"
    return f"{min(xs):.0f}..{max(xs):.0f}"


def machine_info() -> dict:
    import platform

    info = {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()}
    try:
        info["loadavg_at_start"] = os.getloadavg()
    except OSError:
        pass
    return info
