"""Shared fixtures. ROS tests run their nodes as separate processes on a DDS domain of
their own, with discovery limited to this host, and always end them (also on failure)."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ros_domains import module_domain

REPO = Path(__file__).resolve().parents[1]


def load_script(relpath: str):
    """The module of a script that is not in the package (``bench/x.py``, ``scripts/x.py``),
    loaded from its file: those folders are not packages, and a test must run what a user runs."""
    path = REPO / relpath
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _domain_id() -> int:
    # 0..101 and 215..232 are the valid ROS 2 domain ids on Linux; keep clear of 0 (default)
    return 1 + (os.getpid() % 100)


def _test_domain(request) -> int:
    """The test module's own ``DOMAIN`` if it sets one (modules that run at the same time keep
    apart), else this run's."""
    return int(getattr(request.module, "DOMAIN", module_domain(_domain_id())))


@pytest.fixture
def ros_env(tmp_path, request):
    """Environment for processes started by a test: own ROS_DOMAIN_ID, LOCALHOST discovery, plus
    the test module's ``PROCESS_ENV`` (a dict) if it has one."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(_test_domain(request))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env.update(getattr(request.module, "PROCESS_ENV", {}))
    return env


class Processes:
    """Start console entry points as their own process groups; end all of them at teardown."""

    def __init__(self, env, log_dir: Path):
        self.env = env
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, module: str, *args: str, env_extra: dict | None = None) -> subprocess.Popen:
        env = dict(self.env, **(env_extra or {}))
        log = open(self.log_dir / f"{name}.log", "w")
        proc = subprocess.Popen([sys.executable, "-m", module, *args], env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, cwd=str(REPO))
        self.procs.append((name, proc))
        return proc

    def log(self, name: str) -> str:
        p = self.log_dir / f"{name}.log"
        return p.read_text() if p.exists() else ""

    def stop(self, proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 10.0) -> int:
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        return proc.returncode

    def stop_all(self) -> None:
        for _, proc in reversed(self.procs):
            self.stop(proc)


@pytest.fixture
def processes(ros_env, tmp_path):
    procs = Processes(ros_env, tmp_path)
    try:
        yield procs
    finally:
        procs.stop_all()


def wait_for(predicate, timeout: float, interval: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def first_answer(send, answered, timeout: float = 30.0, retry_s: float = 2.0, what: str = "the first answer"):
    """Handshake for a node's first answer: ``send()`` an observation and wait for ``answered()``
    (truthy), sending it again every ``retry_s`` until ``timeout``; returns ``answered()``'s value.

    Seeing the node's command publisher in this process's graph (and the node's readers matched
    by our writers) says nothing of whether the node's command *writer* has matched our reader
    yet (the two sides discover each other independently), and a volatile writer does not keep
    what it published before that for a reader it meets later. The policy nodes answer a repeated
    observation again with the same command (without stepping their policy), so repeating it
    until an answer comes back is the handshake; once one came, every later one is delivered
    (reliable, keep-all at our end)."""
    deadline = time.monotonic() + timeout
    while True:
        send()
        try:
            return wait_for(answered, min(retry_s, max(0.0, deadline - time.monotonic())), what=what)
        except AssertionError:
            if time.monotonic() >= deadline:
                raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}") from None


@pytest.fixture
def probe(request, monkeypatch, tmp_path):
    """An rclpy node in the test process on the test's domain (LOCALHOST discovery), spun in a
    background thread; shut down after the test, also when it fails."""
    name = request.module.__name__.rsplit(".", 1)[-1] + "_probe"
    with _ros_probe(_test_domain(request), monkeypatch, tmp_path, name) as node:
        yield node


@contextlib.contextmanager
def _ros_probe(domain: int, monkeypatch, tmp_path: Path, name: str):
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "probe_log"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"{name}_{os.getpid()}", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        yield node
    finally:
        ex.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        th.join(timeout=5.0)
