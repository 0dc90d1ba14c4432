"""``usv-formation benchmark``: the paper's comparisons (Figs. 7-12) in one command, one folder.

    usv-formation benchmark --budget smoke --out out/bench_smoke        every file, in a few minutes
    usv-formation benchmark --budget paper --out out/bench_paper        the paper's scale
    usv-formation benchmark --budget short --only fig9 --episodes 200   some parts, other Fig. 9 size
    usv-formation benchmark --write-results docs/results.md --out out/bench_paper   the document

Parts (``--only``):

- ``fig7``: training curves of the virtual leader, G-PPO vs SAC vs DDPG (10 dynamic
  obstacles): success rate, navigation time and average reward (statistics of the last 200
  training episodes at each update) against training episodes, mean and min-max band over
  seeds. ``fig7_training.csv`` (every history row), ``fig7_training.png``, the trained models
  in ``fig7/``.
- ``fig8``: the same for the followers, MHA-MAPPO vs MAPPO with 2, 3, 4 and 6 followers
  behind the shipped G-PPO leader: ``fig8_training.csv``, ``fig8_<n>_followers.png``, models
  in ``fig8/``.
- ``fig9``: success rate and navigation time against the number of dynamic obstacles (1..10)
  on fresh seeds (episode k of a cell on seed base + k, so every method meets the same
  arenas; bases 100000 for the leader, 200000 for the followers): ``fig9_leader.*`` (G-PPO,
  SAC, DDPG, APF, DWA, and LOS: ours, not the paper's), ``fig9_follower_models.*``
  (MHA-MAPPO with 2, 3, 4, 6 followers: Fig. 9c-d), ``fig9_follower_methods.*`` (6 followers:
  MHA-MAPPO, MAPPO, F-ORCA, F-APF: Fig. 9e-f), each as ``.csv``, ``.md`` and ``.png``. The
  shipped models by default; ``--fig9-models trained`` evaluates those this run trained.
- ``fig10`` / ``fig11`` / ``fig12``: the scripted scenarios (hexagon of 6 forming up, triangle
  of 3 past a static obstacle, 6 among 5 target ships) as ROS 2 processes (sim_node,
  leader_node, follower_nodes) with the shipped models, each in its folder with the MCAP bag,
  the four-panel figure (trajectories, speeds, rudder angles, formation error) and
  ``summary.json``.

Every run writes ``manifest.json`` (budget, command, code version, wall time per part, what
was skipped and why) and ``summary.md``; each part's files are written as soon as the part
(for the training parts: each training run) is done, and ``--resume`` reuses the finished
runs and cells of an earlier run into the same folder with the same settings. A method that
is not available (not implemented, no shipped model) is recorded as skipped with the reason
(rows with status ``skipped`` in the CSV), never given a number. Exit status 1 when a method
failed with an unexpected error (also recorded), 2 for bad input.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import shutil
import sys
import time
import traceback
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from .kept_blocks import KeptBlockError, merge_kept, read_kept

PARTS = ("fig7", "fig8", "fig9", "fig10", "fig11", "fig12")
OBSTACLES = tuple(range(1, 11))
FOLLOWER_COUNTS = (2, 3, 4, 6)
LEADER_SEED_BASE = 100_000
FOLLOWER_SEED_BASE = 200_000
LEADER_TRAIN_OBSTACLES = 10  # the leader's training arena (docs/learning.md: the shipped G-PPO)
FOLLOWER_TRAIN_OBSTACLES = 5  # the followers' (docs/learning.md: the shipped MHA-MAPPO models)
# Fig. 7's task for all three learners, so that they race to the same objective: the rewards
# `usv-formation train leader` applies by default and Table 1's discount. Not the shipped G-PPO's
# (safety weight 0.05, gamma 0.98): under those none of the three had a success by 3000
# episodes (docs/benchmarks.md), and the shipped G-PPO's own history has its first at ~7,300.
LEADER_REWARD_OVERRIDES = {"safety_form": "shaped", "safety_weight": 0.01, "distance_weight": 1.0, "yaw_weight": 0.2}
LEADER_GAMMA = 0.95

# (method, label, in the paper)
LEADER_METHODS = (("gppo", "G-PPO", True), ("sac", "SAC", True), ("ddpg", "DDPG", True), ("apf", "APF", True),
                  ("dwa", "DWA", True), ("los", "LOS (ours, not in the paper)", False))
FOLLOWER_METHODS = (("mha_mappo", "MHA-MAPPO"), ("mappo", "MAPPO"), ("forca", "F-ORCA"), ("fapf", "F-APF"))
TRAIN_LEADER = (("gppo", "G-PPO"), ("sac", "SAC"), ("ddpg", "DDPG"))
TRAIN_FOLLOWER = (("mha", "mha_mappo", "MHA-MAPPO"), ("concat", "mappo", "MAPPO"))
SCENARIOS = {"fig10": ("hexagon", "fig10_hexagon", "Fig. 10: hexagon of 6 forming up around a stationary leader"),
             "fig11": ("triangle_static", "fig11_triangle_static", "Fig. 11: triangle of 3 past a static obstacle"),
             "fig12": ("six_dynamic", "fig12_six_dynamic", "Fig. 12: 6 followers among 5 non-autonomous ships")}
COLORS = {"G-PPO": "tab:red", "SAC": "tab:blue", "DDPG": "tab:green", "MHA-MAPPO": "tab:red", "MAPPO": "tab:blue",
          "APF": "tab:purple", "DWA": "tab:orange", "F-ORCA": "tab:green", "F-APF": "tab:purple"}


@dataclass(frozen=True)
class Budget:
    """How much of everything one run does. Training runs are per method and seed."""

    name: str
    about: str
    seeds: int  # training seeds per method (seed, seed + 1, ...)
    leader_episodes: int  # Fig. 7: G-PPO, SAC and DDPG each train until this many training episodes have ended
    leader_envs: int
    sb3_envs: int
    sb3_log_every: int  # transitions between SAC / DDPG history rows
    follower_episodes: int  # MHA-MAPPO / MAPPO: train until this many episodes have ended
    follower_envs: int
    pretrain_iterations: int  # DAgger iterations imitating F-ORCA before MAPPO (as `train followers`)
    pretrain_steps: int  # environment steps per DAgger iteration
    fig9_episodes: int  # episodes per Fig. 9 cell (method x obstacle count)
    ros_duration_s: float | None  # Figs. 10-12: scenario duration override (None: the scenario's own)
    ros_timeout_s: float  # wall-clock limit per ROS scenario run


BUDGETS = {
    "smoke": Budget("smoke", "every file, in 2-3 minutes: tiny training, 3 episodes per Fig. 9 cell, 25 s scenarios",
                    seeds=1, leader_episodes=10, leader_envs=16, sb3_envs=4, sb3_log_every=150,
                    follower_episodes=6, follower_envs=8, pretrain_iterations=1, pretrain_steps=16,
                    fig9_episodes=3, ros_duration_s=25.0, ros_timeout_s=240.0),
    "short": Budget("short", "about 30 minutes: 2 seeds, 1000 G-PPO / SAC / DDPG and 200 follower training episodes, "
                    "100 episodes per Fig. 9 cell, full scenarios",
                    seeds=2, leader_episodes=1000, leader_envs=64, sb3_envs=16, sb3_log_every=5000,
                    follower_episodes=200, follower_envs=32, pretrain_iterations=2, pretrain_steps=64,
                    fig9_episodes=100, ros_duration_s=None, ros_timeout_s=600.0),
    "hour": Budget("hour", "about 1.5 hours on 2 cores: Fig. 9 at the paper's 500 episodes per cell, full scenarios, "
                   "G-PPO, SAC and DDPG 3000 training episodes each; 2 seeds, 1000 follower episodes",
                   seeds=2, leader_episodes=3000, leader_envs=128, sb3_envs=16, sb3_log_every=10_000,
                   follower_episodes=1000, follower_envs=32, pretrain_iterations=4, pretrain_steps=128,
                   fig9_episodes=500, ros_duration_s=None, ros_timeout_s=900.0),
    "paper": Budget("paper", "the paper's scale: 10,000 training episodes per run (Figs. 7-8), 3 seeds, "
                    "500 episodes per Fig. 9 cell, full scenarios; about 9 hours on 2 cores (SAC/DDPG ~3 h, Fig. 8 ~6 h)",
                    seeds=3, leader_episodes=10_000, leader_envs=128, sb3_envs=16,
                    sb3_log_every=10_000, follower_episodes=10_000, follower_envs=64, pretrain_iterations=4,
                    pretrain_steps=128, fig9_episodes=500, ros_duration_s=None, ros_timeout_s=900.0),
}
# SAC / DDPG at the paper's scale: 10,000 episodes x ~170-190 transitions (G-PPO's measured mean
# episode length: 1.9 M steps for its first 10,000 training episodes at 10 obstacles). Wall times
# measured on this 2-core machine: docs/benchmarks.md, "The paper's comparisons".


def budget_table() -> str:
    """The budgets as a plain-text table (for --help and the manifest)."""
    names = [f.name for f in fields(Budget) if f.name not in ("name", "about")]
    rows = [["budget", *names]] + [[b.name, *(str(getattr(b, n)) for n in names)] for b in BUDGETS.values()]
    lines = []
    for col in range(1, len(names) + 1):
        lines.append(f"  {rows[0][col]:20s} " + " ".join(f"{r[col]:>10s}" for r in rows[1:]))
    head = f"  {'':20s} " + " ".join(f"{b.name:>10s}" for b in BUDGETS.values())
    about = "\n".join(f"  {b.name}: {b.about}" for b in BUDGETS.values())
    return head + "\n" + "\n".join(lines) + "\n" + about


class BenchmarkError(ValueError):
    """Bad input to the benchmark (shown as a one-line error, exit status 2)."""


def parse_only(text: str | None) -> list[str]:
    if not text:
        return list(PARTS)
    parts = [p.strip() for p in text.split(",") if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad or not parts:
        raise BenchmarkError(f"--only {text!r}: unknown part(s) {bad}; allowed: {list(PARTS)} (comma-separated)")
    return [p for p in PARTS if p in parts]


# --------------------------------------------------------------------------- helpers
def _finite(x) -> float | None:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None or (isinstance(r.get(k), float) and not math.isfinite(r[k]))
                            else r[k]) for k in columns})
    tmp.replace(path)


def read_csv(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _json_dump(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=_json_default))
    tmp.replace(path)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


TRAIN_COLUMNS = ["figure", "method", "label", "seed", "followers", "obstacles", "update", "steps", "episodes",
                 "success_rate", "collision_rate", "navigation_time_s", "return", "wall_s"]
CURVE_METRICS = (("success_rate", "success rate (last 200 episodes)"),
                 ("navigation_time_s", "navigation time (s, successes)"),
                 ("return", "average reward (last 200 episodes)"))


def history_rows(figure: str, method: str, label: str, seed: int, followers: int | None, history: list[dict]) -> list[dict]:
    """A trainer's history (rows of learn.training.recent_episodes + counters) as CSV rows."""
    out = []
    for k, h in enumerate(history):
        out.append({"figure": figure, "method": method, "label": label, "seed": seed, "followers": followers,
                    "obstacles": h.get("obstacles"), "update": k + 1, "steps": h.get("steps"),
                    "episodes": h.get("episodes"), "success_rate": _finite(h.get("success_rate")),
                    "collision_rate": _finite(h.get("collision_rate")), "navigation_time_s": _finite(h.get("time")),
                    "return": _finite(h.get("return")), "wall_s": _finite(h.get("wall_s"))})
    return out


def _curve_band(curves: list[tuple[np.ndarray, np.ndarray]], n: int = 120):
    """Seeds' curves (x, y) on a common x grid (their overlap): grid, mean, min, max, #seeds."""
    curves = [(x[np.isfinite(y)], y[np.isfinite(y)]) for x, y in curves]
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        return None
    if len(curves) == 1 or any(len(x) < 2 for x, _ in curves):
        x, y = max(curves, key=lambda c: len(c[0]))
        return x, y, y, y, 1
    lo, hi = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)
    if hi <= lo:
        x, y = curves[0]
        return x, y, y, y, 1
    grid = np.linspace(lo, hi, n)
    ys = np.array([np.interp(grid, x, y) for x, y in curves])
    return grid, ys.mean(axis=0), ys.min(axis=0), ys.max(axis=0), len(curves)


def shipped_fig8(out: Path) -> list[str]:
    """Fig. 8(d) at the shipped models' own scale: the training histories that the shipped
    6-follower MHA-MAPPO and MAPPO models left (``usv_formation/models/*_6_followers.history.json``,
    one seed each; their stages are in the sidecars' ``lineage``), as ``fig8_shipped_training.csv`` and
    ``fig8_shipped_6_followers.png``. Nothing is trained here; returns the files written."""
    from ..policies.checkpoints import MODELS_DIR

    rows: list[dict] = []
    for method, label in (("mha_mappo", "MHA-MAPPO (shipped)"), ("mappo", "MAPPO (shipped)")):
        hist = Path(MODELS_DIR) / f"{method}_6_followers.history.json"
        if hist.exists():
            rows += history_rows("fig8_shipped", method, label, 0, 6, json.loads(hist.read_text()))
    if not rows:
        return []
    _write_csv(out / "fig8_shipped_training.csv", rows, TRAIN_COLUMNS)
    plot_training(rows, out / "fig8_shipped_6_followers.png",
                  "Fig. 8(d) at the shipped models' scale: 6 followers, one seed (stages: the sidecars' lineage)")
    return ["fig8_shipped_training.csv", "fig8_shipped_6_followers.png"]


def plot_training(rows: list[dict], path: Path, title: str, x: str = "episodes", target: float | None = None) -> Path:
    """Three panels (success, navigation time, average reward) against training episodes (``x``
    = 'episodes') or environment steps ('steps'); per method (``label``) the mean over seeds and
    the min-max band. ``target``: a dashed line on the success panel."""
    if x not in ("episodes", "steps"):
        raise ValueError(f"x = {x!r} is unknown; allowed: ['episodes', 'steps']")
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    methods = list(dict.fromkeys(r["label"] for r in rows))
    for label in methods:
        mrows = [r for r in rows if r["label"] == label]
        seeds = sorted({r["seed"] for r in mrows})
        color = COLORS.get(label)
        for ax, (key, ylabel) in zip(axes, CURVE_METRICS):
            curves = []
            for s in seeds:
                sr = [r for r in mrows if r["seed"] == s and r.get(x) not in (None, "")]
                xs = np.array([float(r[x]) for r in sr])
                y = np.array([np.nan if r.get(key) in (None, "") else float(r[key]) for r in sr])
                curves.append((xs, y))
            band = _curve_band(curves)
            if band is None:
                continue
            grid, mean, lo, hi, ns = band
            ax.plot(grid, mean, color=color, marker="o" if len(grid) < 20 else None, ms=3,
                    label=f"{label} ({'mean of ' if ns > 1 else ''}{ns} seed{'s' if ns > 1 else ''})")
            if ns > 1:
                ax.fill_between(grid, lo, hi, color=color, alpha=0.2, lw=0)
            ax.set_ylabel(ylabel)
    for ax, (_, ylabel) in zip(axes, CURVE_METRICS):
        ax.set_xlabel("training episodes (ended)" if x == "episodes" else "environment steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if not ax.lines:
            ax.text(0.5, 0.5, "no data yet (no successful training episode)" if "time" in ylabel else "no data",
                    transform=ax.transAxes, ha="center", va="center", color="0.4")
    axes[0].set_ylim(-0.02, 1.02)
    if target is not None:
        axes[0].axhline(target, color="grey", ls="--", lw=0.8)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle(title + " (lines: mean over seeds; bands: min-max)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


FIG9_COLUMNS = ["figure", "method", "label", "in_paper", "followers", "leader", "model", "obstacles", "episodes", "seed",
                "success_rate", "navigation_time_s", "collision_rate", "timeout_rate", "average_reward",
                "follower_collision_rate", "mean_formation_error_m", "wall_s", "status", "reason"]


def plot_fig9(rows: list[dict], path: Path, title: str) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for label in dict.fromkeys(r["label"] for r in rows):
        ok = [r for r in rows if r["label"] == label and r["status"] == "ok"]
        if not ok:
            continue
        x = np.array([int(r["obstacles"]) for r in ok])
        sr = np.array([float(r["success_rate"]) for r in ok])
        nt = np.array([np.nan if r["navigation_time_s"] in (None, "") else float(r["navigation_time_s"]) for r in ok])
        style = dict(color=COLORS.get(label), marker="o", ms=4)
        if label.startswith("LOS") or "ours" in label:
            style.update(ls="--", color="0.4")
        axes[0].plot(x, sr, label=label, **style)
        axes[1].plot(x, nt, label=label, **style)
    axes[0].set_ylabel("success rate")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].set_ylabel("navigation time (s, successful episodes)")
    skipped = sorted({r["label"] for r in rows if r["status"] != "ok"})
    for ax in axes:
        ax.set_xlabel("dynamic obstacles")
        ax.set_xticks(list(OBSTACLES))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    n_ep = sorted({r["episodes"] for r in rows if r["status"] == "ok"})
    fig.suptitle(title + f" ({'/'.join(map(str, n_ep))} episodes per point"
                 + (f"; skipped: {', '.join(skipped)}" if skipped else "") + ")", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fmt(v, digits: int) -> str:
    if v in (None, ""):
        return "–"
    return f"{float(v):.{digits}f}"


def fig9_markdown(rows: list[dict], title: str) -> str:
    """Methods x obstacle counts: success rate, navigation time and collision rate tables."""
    labels = list(dict.fromkeys(r["label"] for r in rows))
    obs = sorted({int(r["obstacles"]) for r in rows})
    out = [f"### {title}", ""]
    eps = sorted({str(r["episodes"]) for r in rows if r["status"] == "ok"})
    seeds = sorted({str(r["seed"]) for r in rows if r["status"] == "ok"})
    out.append(f"{'/'.join(eps) or '–'} episodes per cell; episode k on seed {'/'.join(seeds) or '–'} + k "
               "(the same arenas for every method). Navigation time: mean over successful episodes (– : none).")
    out.append("")
    for key, name, digits in (("success_rate", "success rate", 3), ("navigation_time_s", "navigation time (s)", 1),
                              ("collision_rate", "collision rate", 3)):
        out.append(f"**{name}** by number of dynamic obstacles")
        out.append("")
        out.append("| method | " + " | ".join(str(n) for n in obs) + " |")
        out.append("|---|" + "---:|" * len(obs))
        for label in labels:
            cells = {int(r["obstacles"]): r for r in rows if r["label"] == label}
            if all(c["status"] != "ok" for c in cells.values()):
                out.append(f"| {label} | " + " | ".join(["skipped"] * len(obs)) + " |")
                continue
            out.append(f"| {label} | " + " | ".join(_fmt(cells[n].get(key), digits) if n in cells and cells[n]["status"] == "ok"
                                                     else "skipped" for n in obs) + " |")
        out.append("")
    skipped = {r["label"]: r["reason"] for r in rows if r["status"] != "ok"}
    for label, reason in skipped.items():
        out.append(f"- {label}: skipped ({reason})")
    if skipped:
        out.append("")
    return "\n".join(out)


# --------------------------------------------------------------------------- the run
class Benchmark:
    def __init__(self, budget: Budget, out: Path, *, seed: int = 0, parts=PARTS, fig9_episodes: int | None = None,
                 fig9_models: str = "shipped", resume: bool = False, leader_seed: int = LEADER_SEED_BASE,
                 follower_seed: int = FOLLOWER_SEED_BASE, command: str | None = None, progress: bool = True):
        self.budget = budget
        self.out = Path(out)
        self.seed = int(seed)
        self.parts = list(parts)
        self.fig9_episodes = int(fig9_episodes or budget.fig9_episodes)
        self.fig9_models = fig9_models
        self.resume = resume
        self.leader_seed = int(leader_seed)
        self.follower_seed = int(follower_seed)
        self.progress = progress
        self.errors = 0
        self._cells: dict[str, list] = {}  # Fig. 9 results by spec, shared by tables (MHA-MAPPO x6 is in two)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "runs").mkdir(exist_ok=True)
        old = self.out / "manifest.json"
        # what an earlier run left in the folder for the parts not run now stays described
        prev = json.loads(old.read_text()) if old.exists() else {}
        from ..version import code_version

        self.manifest = {
            "command": command, "budget": asdict(budget), "seed": self.seed,
            "training_seeds": self.train_seeds, "parts_requested": self.parts,
            "fig9": {"episodes_per_cell": self.fig9_episodes, "obstacles": list(OBSTACLES), "models": fig9_models,
                     "leader_seed_base": self.leader_seed, "follower_seed_base": self.follower_seed,
                     "follower_leader": "gppo (shipped usv_formation/models/gppo_leader.pt)"},
            "code_version": code_version(), "python": platform.python_version(), "host": platform.node(),
            "cpus": os.cpu_count(), "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "parts": {p: v for p, v in prev.get("parts", {}).items() if resume or p not in self.parts},
            "skipped": [s for s in prev.get("skipped", []) if s.get("part") not in self.parts],
            "resumed": bool(resume),
        }
        self._save_manifest()

    @property
    def train_seeds(self) -> list[int]:
        return [self.seed + k for k in range(self.budget.seeds)]

    # ---------------------------------------------------------------- bookkeeping
    def _save_manifest(self) -> None:
        _json_dump(self.out / "manifest.json", self.manifest)
        (self.out / "summary.md").write_text(render_markdown(self.out, image_prefix=""))

    def _skip(self, part: str, method: str, reason: str, kind: str = "unavailable") -> None:
        self.manifest["skipped"].append({"part": part, "method": method, "kind": kind, "reason": reason})
        if kind == "error":
            self.errors += 1
        self._echo(f"[benchmark] {part}: {method} skipped ({kind}): {reason}")

    def _echo(self, text: str) -> None:
        from tqdm import tqdm

        tqdm.write(text, file=sys.stderr)

    def _unit(self, name: str, spec: dict, fn):
        """Run ``fn()`` (a JSON-able result) once; with --resume reuse a stored result of the same spec."""
        path = self.out / "runs" / f"{name}.json"
        spec = json.loads(json.dumps(spec, default=_json_default))
        if self.resume and path.exists():
            stored = json.loads(path.read_text())
            if stored.get("spec") == spec:
                return stored["result"]
        result = fn()
        _json_dump(path, {"spec": spec, "result": result})
        return result

    def _failure(self, exc: BaseException) -> tuple[str, str]:
        """(kind, reason) of a method that could not run: 'unavailable' for a method or model that
        does not exist (yet), 'error' otherwise (with the traceback in the run's log)."""
        msg = f"{type(exc).__name__}: {exc}".strip()
        unknown = isinstance(exc, ValueError) and ("unknown" in str(exc) or "allowed" in str(exc))
        if isinstance(exc, (ImportError, FileNotFoundError, NotImplementedError)) or unknown:
            return "unavailable", msg
        log = self.out / "errors.log"
        with open(log, "a") as f:
            f.write(f"---- {time.strftime('%H:%M:%S')}\n{''.join(traceback.format_exception(exc))}\n")
        return "error", msg + f" (traceback in {log.name})"

    def run(self) -> int:
        import torch

        torch.set_num_threads(1)
        for part in self.parts:
            t0 = time.time()
            self._echo(f"[benchmark] {part} ({self.budget.name} budget) ...")
            getattr(self, f"_{part}" if part in ("fig7", "fig8", "fig9") else "_ros")(part)
            wall = round(time.time() - t0, 2)
            before = self.manifest["parts"].get(part, {})
            # with --resume, the time of the earlier invocations that did the reused work counts too
            total = wall + (before.get("wall_s_total", before.get("wall_s", 0.0)) if self.resume else 0.0)
            self.manifest["parts"][part] = {**before, "budget": self.budget.name, "wall_s": wall,
                                            "wall_s_total": round(total, 2), "command": self.manifest["command"],
                                            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            self._save_manifest()
            self._echo(f"[benchmark] {part} done in {time.time() - t0:.1f} s")
        self.manifest["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self.manifest["errors"] = self.errors
        self._save_manifest()
        return 1 if self.errors else 0

    # ---------------------------------------------------------------- training
    def _train_to_episodes(self, trainer, target: int, desc: str) -> dict:
        """Update ``trainer`` (G-PPO or MAPPO) one rollout at a time until ``target`` training
        episodes have ended; its history rows are statistics of the last 200 episodes."""
        from tqdm import tqdm

        t0 = time.time()
        if hasattr(trainer, "pretrain"):
            trainer.pretrain(progress=False)
        pretrain_s = time.time() - t0
        per_update = trainer.cfg.n_envs * trainer.cfg.rollout_steps
        with tqdm(total=target, desc=desc, unit="ep", disable=not self.progress, file=sys.stderr) as bar:
            while len(trainer.episodes) < target:
                trainer.cfg.total_steps = trainer.steps + per_update
                trainer.train(progress=False)
                rec = trainer.history[-1]
                bar.update(min(len(trainer.episodes), target) - bar.n)
                bar.set_postfix(steps=trainer.steps, success=f"{rec['success_rate']:.2f}")
        return {"pretrain_s": pretrain_s, "wall_s": time.time() - t0, "steps": trainer.steps,
                "episodes": len(trainer.episodes)}

    def _fig7(self, part: str) -> None:
        rows: list[dict] = []
        models: dict = {}
        csv_path = self.out / "fig7_training.csv"
        (self.out / "fig7").mkdir(exist_ok=True)
        for seed in self.train_seeds:
            for method, label in TRAIN_LEADER:
                if any(s["part"] == part and s["method"] == method for s in self.manifest["skipped"]):
                    continue
                try:
                    res = self._train_leader(method, seed)
                except Exception as exc:  # noqa: BLE001 - recorded, the other methods go on
                    kind, reason = self._failure(exc)
                    self._skip(part, method, reason, kind)
                    continue
                models.setdefault(method, {})[str(seed)] = res["model"]
                rows += history_rows("fig7", method, label, seed, None, res["history"])
                _write_csv(csv_path, rows, TRAIN_COLUMNS)
                self.manifest["parts"].setdefault(part, {}).setdefault("runs", {})[f"{method}_seed{seed}"] = {
                    k: v for k, v in res.items() if k != "history"}
                self._save_manifest()
        _write_csv(csv_path, rows, TRAIN_COLUMNS)
        plot_training(rows, self.out / "fig7_training.png",
                      f"Fig. 7: virtual leader training, {LEADER_TRAIN_OBSTACLES} dynamic obstacles")
        self.manifest["parts"].setdefault(part, {})["models"] = models
        self.manifest["parts"][part]["files"] = ["fig7_training.csv", "fig7_training.png"]

    def _train_leader(self, method: str, seed: int) -> dict:
        b = self.budget
        if method == "gppo":
            spec = {"method": method, "seed": seed, "episodes": b.leader_episodes, "envs": b.leader_envs,
                    "obstacles": LEADER_TRAIN_OBSTACLES, "rewards": LEADER_REWARD_OVERRIDES, "gamma": LEADER_GAMMA}
            path = self.out / "fig7" / f"gppo_seed{seed}.pt"

            def run():
                from ..learn.gppo import GPPOConfig, GPPOTrainer

                cfg = GPPOConfig(n_dynamic_obstacles=LEADER_TRAIN_OBSTACLES, n_envs=b.leader_envs, seed=seed,
                                 total_steps=0, gamma=LEADER_GAMMA, reward_overrides=dict(LEADER_REWARD_OVERRIDES))
                tr = GPPOTrainer(cfg)
                info = self._train_to_episodes(tr, b.leader_episodes, f"fig7 G-PPO seed {seed}")
                tr.save(path, {"benchmark": self.budget.name, "train_wall_s": info["wall_s"]})
                return {"model": str(path), "history": tr.history, **info}
        else:
            spec = {"method": method, "seed": seed, "episodes": b.leader_episodes, "envs": b.sb3_envs,
                    "obstacles": LEADER_TRAIN_OBSTACLES, "log_every": b.sb3_log_every,
                    "rewards": LEADER_REWARD_OVERRIDES, "gamma": LEADER_GAMMA}
            path = self.out / "fig7" / f"{method}_seed{seed}.zip"

            def run():
                from ..learn.sb3_leader import train_sb3_leader

                t0 = time.time()
                res = train_sb3_leader(method, None, seed=seed, out=path, n_dynamic_obstacles=LEADER_TRAIN_OBSTACLES,
                                       n_envs=b.sb3_envs, progress=self.progress, log_every=b.sb3_log_every,
                                       checkpoint_every=0, command=self.manifest["command"],
                                       max_episodes=b.leader_episodes, reward_overrides=dict(LEADER_REWARD_OVERRIDES),
                                       gamma=LEADER_GAMMA)
                hist = list(res["history"])
                return {"model": str(path), "history": hist, "wall_s": time.time() - t0,
                        "steps": hist[-1]["steps"] if hist else None, "episodes": hist[-1]["episodes"] if hist else 0}
        res = self._unit(f"fig7_{method}_seed{seed}", spec, run)
        if not Path(res["model"]).exists():  # a resumed unit whose model is gone: train again
            self.resume, was = False, self.resume
            try:
                res = self._unit(f"fig7_{method}_seed{seed}", spec, run)
            finally:
                self.resume = was
        return res

    def _fig8(self, part: str) -> None:
        b = self.budget
        rows: list[dict] = []
        models: dict = {}
        csv_path = self.out / "fig8_training.csv"
        (self.out / "fig8").mkdir(exist_ok=True)
        files = ["fig8_training.csv"]
        for n in FOLLOWER_COUNTS:
            for seed in self.train_seeds:
                for critic, method, label in TRAIN_FOLLOWER:
                    spec = {"method": method, "followers": n, "seed": seed, "episodes": b.follower_episodes,
                            "envs": b.follower_envs, "obstacles": FOLLOWER_TRAIN_OBSTACLES,
                            "pretrain": [b.pretrain_iterations, b.pretrain_steps], "leader": "gppo (shipped)"}
                    path = self.out / "fig8" / f"{method}_{n}_followers_seed{seed}.pt"

                    def run(critic=critic, method=method, label=label, n=n, seed=seed, path=path):
                        from ..learn.mappo import MAPPOConfig, MAPPOTrainer

                        cfg = MAPPOConfig(n_followers=n, critic=critic, n_dynamic_obstacles=FOLLOWER_TRAIN_OBSTACLES,
                                          n_envs=b.follower_envs, total_steps=0, seed=seed,
                                          pretrain_iterations=b.pretrain_iterations, pretrain_steps=b.pretrain_steps)
                        tr = MAPPOTrainer(cfg)
                        info = self._train_to_episodes(tr, b.follower_episodes, f"fig8 {label} x{n} seed {seed}")
                        tr.save(path, {"benchmark": self.budget.name, "train_wall_s": info["wall_s"]})
                        return {"model": str(path), "history": tr.history, **info}

                    try:
                        res = self._unit(f"fig8_{method}_{n}_seed{seed}", spec, run)
                        if not Path(res["model"]).exists():
                            self.resume, was = False, self.resume
                            try:
                                res = self._unit(f"fig8_{method}_{n}_seed{seed}", spec, run)
                            finally:
                                self.resume = was
                    except Exception as exc:  # noqa: BLE001
                        kind, reason = self._failure(exc)
                        self._skip(part, f"{method} x{n}", reason, kind)
                        continue
                    models.setdefault(f"{method}_{n}", {})[str(seed)] = res["model"]
                    rows += history_rows("fig8", method, label, seed, n, res["history"])
                    _write_csv(csv_path, rows, TRAIN_COLUMNS)
                    self.manifest["parts"].setdefault(part, {}).setdefault("runs", {})[f"{method}_{n}_seed{seed}"] = {
                        k: v for k, v in res.items() if k != "history"}
                    self._save_manifest()
            png = self.out / f"fig8_{n}_followers.png"
            plot_training([r for r in rows if r["followers"] == n], png,
                          f"Fig. 8: {n} followers, {FOLLOWER_TRAIN_OBSTACLES} dynamic obstacles, behind the shipped G-PPO leader")
            files.append(png.name)
        _write_csv(csv_path, rows, TRAIN_COLUMNS)
        files += shipped_fig8(self.out)
        self.manifest["parts"].setdefault(part, {})["models"] = models
        self.manifest["parts"][part]["files"] = files

    # ---------------------------------------------------------------- Fig. 9
    def _trained_model(self, part: str, key: str) -> str | None:
        """The model of the first training seed of this run's ``part`` ('fig7'/'fig8'), if any."""
        m = self.manifest["parts"].get(part, {}).get("models", {}).get(key, {})
        path = m.get(str(self.train_seeds[0])) if m else None
        return path if path and Path(path).exists() else None

    def _leader_model(self, method: str) -> tuple[str | None, str | None]:
        """(model path or None, reason it is missing or None)."""
        from ..policies.checkpoints import shipped_model

        if method not in ("gppo", "sac", "ddpg"):
            return None, None
        if self.fig9_models == "trained":
            p = self._trained_model("fig7", method)
            return (p, None) if p else (None, f"no {method} model trained by fig7 in {self.out} (run fig7 first)")
        name = "gppo_leader.pt" if method == "gppo" else f"{method}_leader.zip"
        p = shipped_model(name)
        return (str(p), None) if p.exists() else (None, f"no shipped model usv_formation/models/{name}")

    def _follower_model(self, method: str, n: int) -> tuple[str | None, str | None]:
        from ..policies.checkpoints import shipped_follower_model

        if method not in ("mha_mappo", "mappo"):
            return None, None
        if self.fig9_models == "trained":
            p = self._trained_model("fig8", f"{method}_{n}")
            return (p, None) if p else (None, f"no {method} x{n} model trained by fig8 in {self.out} (run fig8 first)")
        p = shipped_follower_model(n, method)
        return (str(p), None) if p.exists() else (None, f"no shipped model usv_formation/models/{p.name}")

    def _fig9_table(self, part: str, name: str, title: str, entries: list[dict]) -> list[dict]:
        """Evaluate every entry (a method) at 1..10 obstacles; write ``<name>.csv/.md/.png``."""
        from tqdm import tqdm

        from ..learn.evaluate import evaluate_followers, evaluate_leader

        E = self.fig9_episodes
        rows: list[dict] = []
        bar = tqdm(total=len(entries) * len(OBSTACLES), desc=name, unit="cell", disable=not self.progress, file=sys.stderr)
        for e in entries:
            base = {"figure": name, "method": e["method"], "label": e["label"], "in_paper": e.get("in_paper", True),
                    "followers": e.get("followers"), "leader": e.get("leader"), "model": e.get("model"),
                    "episodes": E, "seed": e["seed"]}
            if e.get("missing"):
                self._skip(part, f"{name}:{e['label']}", e["missing"])
                rows += [{**base, "obstacles": n, "status": "skipped", "reason": e["missing"]} for n in OBSTACLES]
                bar.update(len(OBSTACLES))
                continue
            spec = {k: base[k] for k in ("method", "followers", "leader", "model", "episodes", "seed")}
            spec["model_mtime"] = os.path.getmtime(e["model"]) if e.get("model") else None

            def cells(e=e):
                out = []
                for n in OBSTACLES:
                    t0 = time.time()
                    if e.get("followers"):
                        r = evaluate_followers(e["method"], model=e.get("model"), n_followers=e["followers"],
                                               obstacles=n, episodes=E, seed=e["seed"], leader="gppo")
                    else:
                        r = evaluate_leader(e["method"], model=e.get("model"), obstacles=n, episodes=E, seed=e["seed"])
                    out.append({**r, "wall_s": time.time() - t0})
                    bar.update(1)
                return out

            n0 = bar.n
            key = json.dumps(spec, sort_keys=True, default=_json_default)
            try:
                if key not in self._cells:
                    self._cells[key] = self._unit(f"{name}_{e['method']}_{e.get('followers') or 'leader'}", spec, cells)
                res = self._cells[key]
            except Exception as exc:  # noqa: BLE001
                kind, reason = self._failure(exc)
                self._skip(part, f"{name}:{e['label']}", reason, kind)
                rows += [{**base, "obstacles": n, "status": "skipped", "reason": reason} for n in OBSTACLES]
                bar.update(len(OBSTACLES) - (bar.n - n0))
                continue
            bar.update(len(OBSTACLES) - (bar.n - n0))
            for r in res:
                rows.append({**base, "obstacles": r["obstacles"], "success_rate": r["success_rate"],
                             "navigation_time_s": r.get("navigation_time_s"), "collision_rate": r.get("collision_rate"),
                             "timeout_rate": r.get("timeout_rate"), "average_reward": r.get("average_reward"),
                             "follower_collision_rate": r.get("follower_collision_rate"),
                             "mean_formation_error_m": r.get("mean_formation_error_m"), "wall_s": r["wall_s"],
                             "status": "ok", "reason": ""})
            _write_csv(self.out / f"{name}.csv", rows, FIG9_COLUMNS)
        bar.close()
        _write_csv(self.out / f"{name}.csv", rows, FIG9_COLUMNS)
        (self.out / f"{name}.md").write_text(fig9_markdown(rows, title) + "\n")
        plot_fig9(rows, self.out / f"{name}.png", title)
        return rows

    def _fig9(self, part: str) -> None:
        leader = []
        for method, label, in_paper in LEADER_METHODS:
            model, missing = self._leader_model(method)
            leader.append({"method": method, "label": label, "in_paper": in_paper, "model": model, "missing": missing,
                           "seed": self.leader_seed})
        self._fig9_table(part, "fig9_leader", "Fig. 9a-b: virtual leader methods", leader)
        self._save_manifest()
        models = []
        for n in FOLLOWER_COUNTS:
            model, missing = self._follower_model("mha_mappo", n)
            models.append({"method": "mha_mappo", "label": f"MHA-MAPPO, {n} followers", "followers": n,
                           "leader": "gppo", "model": model, "missing": missing, "seed": self.follower_seed})
        self._fig9_table(part, "fig9_follower_models", "Fig. 9c-d: MHA-MAPPO models for 2, 3, 4, 6 followers", models)
        self._save_manifest()
        methods = []
        for method, label in FOLLOWER_METHODS:
            model, missing = self._follower_model(method, 6)
            methods.append({"method": method, "label": label, "followers": 6, "leader": "gppo", "model": model,
                            "missing": missing, "seed": self.follower_seed})
        self._fig9_table(part, "fig9_follower_methods", "Fig. 9e-f: follower methods, 6 followers", methods)
        self.manifest["parts"].setdefault(part, {})["files"] = [f"fig9_{t}.{x}" for t in ("leader", "follower_models", "follower_methods")
                                                                for x in ("csv", "md", "png")]

    # ---------------------------------------------------------------- Figs. 10-12
    def _ros(self, part: str) -> None:
        from ..core.scenario import load_scenario, scenario_path
        from .ros_run import run_ros_scenario

        scenario, folder, about = SCENARIOS[part]
        out = self.out / folder
        b = self.budget
        sc = load_scenario(scenario)
        # the trained leader in every scenario; with cruise_speed 0 (Fig. 10) it keeps still
        leader_policy = "gppo"
        notes = []
        if sc.cruise_speed == 0:
            notes.append("the virtual leader is stationary (cruise_speed 0): leader_node's gppo policy holds it")
        scen_arg = scenario
        if b.ros_duration_s is not None and b.ros_duration_s < sc.duration:
            import yaml

            raw = yaml.safe_load(scenario_path(scenario).read_text())
            raw["/**"]["ros__parameters"]["scenario"]["duration"] = float(b.ros_duration_s)
            out.mkdir(parents=True, exist_ok=True)
            p = out / f"{scenario}.yaml"
            p.write_text(f"# {scenario} with the {b.name} budget's duration ({b.ros_duration_s:g} s instead of "
                         f"{sc.duration:g} s)\n" + yaml.safe_dump(raw, sort_keys=False))
            scen_arg = str(p)
            notes.append(f"duration shortened to {b.ros_duration_s:g} s (budget {b.name}; the scenario's own: {sc.duration:g} s)")
        # the figure is meant to be the in-process run over DDS: a 1 s lockstep timeout can miss a
        # step on a loaded machine (a node's first answer, torch and numba loading, took > 3 s
        # beside a training run), and a missed step changes the run; 5 s costs nothing otherwise
        lockstep_timeout_s = 5.0
        spec = {"scenario": scenario, "duration": b.ros_duration_s, "leader": leader_policy, "followers": "mha_mappo",
                "lockstep_timeout_s": lockstep_timeout_s}
        prev = self.out / "runs" / f"{part}.json"
        if self.resume and prev.exists() and json.loads(prev.read_text()).get("spec") == spec \
                and (out / "summary.json").exists() and (out / "bag").exists():
            s = json.loads(prev.read_text())["result"]
            # the stored paths are those of the folder the run was made in (a copied folder resumes too)
            s = {**s, "bag": str(out / Path(s["bag"]).name), "plot": str(out / Path(s["plot"]).name)}
        else:
            try:
                s = run_ros_scenario(scen_arg, out, seed=0, timeout_s=b.ros_timeout_s, echo=self._echo,
                                     leader_policy=leader_policy, follower_policy="mha_mappo",
                                     lockstep_timeout_s=lockstep_timeout_s)
            except Exception as exc:  # noqa: BLE001
                kind, reason = self._failure(exc)
                self._skip(part, scenario, reason, kind)
                self.manifest["parts"].setdefault(part, {}).update({"scenario": scenario, "folder": folder, "status": "skipped"})
                return
            s = json.loads(json.dumps(s, default=_json_default))
            s["notes"] = notes
            summ = json.loads((out / "summary.json").read_text())
            summ.update({"leader_policy": leader_policy, "follower_policy": "mha_mappo", "models": "shipped",
                         "notes": notes, "figure": about})
            _json_dump(out / "summary.json", summ)
            _json_dump(prev, {"spec": spec, "result": s})
        rel = lambda p: str(Path(p).resolve().relative_to(self.out.resolve()))  # noqa: E731
        self.manifest["parts"].setdefault(part, {}).update({
            "scenario": scenario, "folder": folder, "status": "ok", "about": about, "outcome": s["outcome"],
            "time_s": s["time_s"], "leader_policy": leader_policy, "follower_policy": "mha_mappo", "notes": notes,
            "files": [rel(s["bag"]), rel(s["plot"]), rel(out / "summary.json")]})


# --------------------------------------------------------------------------- Markdown
def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _training_summary(rows: list[dict]) -> list[str]:
    """Per method (and follower count): the last history row, mean over seeds."""
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["label"], r.get("followers") or ""), {}).setdefault(r["seed"], []).append(r)
    out = []
    for (label, n), by_seed in groups.items():
        last = [max(rs, key=lambda r: int(r["update"])) for rs in by_seed.values()]

        def mean(key):
            v = [float(r[key]) for r in last if r.get(key) not in (None, "")]
            return np.mean(v) if v else None

        out.append([label] + ([str(n)] if n != "" else []) + [
            str(len(last)), _fmt(mean("episodes"), 0), _fmt(mean("steps"), 0), _fmt(mean("success_rate"), 3),
            _fmt(mean("navigation_time_s"), 1), _fmt(mean("return"), 1), _fmt(mean("wall_s"), 0)])
    return out


def render_markdown(out: str | Path, image_prefix: str = "", title: str = "Benchmark results") -> str:
    """The Markdown report of a benchmark folder, from its manifest and CSVs only; images are
    linked as ``image_prefix + <file name in the folder>``."""
    out = Path(out)
    man = json.loads((out / "manifest.json").read_text())
    b = man["budget"]
    lines = [f"# {title}", ""]
    lines.append(f"Made by `{man.get('command') or 'usv-formation benchmark'}` (budget `{b['name']}`: {b['about']}), "
                 f"code version `{man.get('code_version')}`, started {man.get('started_utc')}"
                 + (f", finished {man['finished_utc']}" if man.get("finished_utc") else " (not finished)")
                 + f", on {man.get('cpus')} CPUs. Every number below is read from the run's CSV files and manifest.")
    lines += ["", "| part | budget | wall time (s) | made by |", "|---|---|---:|---|"]
    parts = man.get("parts", {})
    for p in sorted(parts, key=lambda p: PARTS.index(p) if p in PARTS else len(PARTS)):
        info = parts[p]
        if "wall_s" in info:
            made_by = f"`{info['command']}`" if info.get("command") else "an earlier invocation into this folder"
            lines.append(f"| {p} | {info.get('budget', b['name'])} | {info.get('wall_s_total', info['wall_s']):.0f} "
                         f"| {made_by} |")
    lines.append("")
    lines.append("Budget: " + ", ".join(f"{k} {v}" for k, v in b.items() if k not in ("name", "about")) + ".")
    lines.append("")
    f7 = out / "fig7_training.csv"
    if f7.exists():
        rows = read_csv(f7)
        lines += ["## Fig. 7: virtual leader training (G-PPO, SAC, DDPG)", "",
                  f"{LEADER_TRAIN_OBSTACLES} dynamic obstacles. Curves: statistics of the last 200 training episodes "
                  "(stochastic policies) at each update, against ended training episodes; lines the mean over seeds, "
                  "bands min-max. G-PPO, SAC and DDPG train for the same number of episodes (the budget's "
                  "leader_episodes; G-PPO stops at the first update, SAC and DDPG at the first step, that reaches it), "
                  "on the same rewards and discount (`train leader`'s default rewards, safety weight "
                  f"{LEADER_REWARD_OVERRIDES['safety_weight']:g}; Table 1's gamma {LEADER_GAMMA:g}).", ""]
        if (out / "fig7_training.png").exists():
            lines += [f"![Fig. 7]({image_prefix}fig7_training.png)", ""]
        lines += _md_table(["method", "seeds", "episodes", "steps", "final success", "navigation time (s)",
                            "average reward", "wall time (s)"], _training_summary(rows)) + [""]
    f8 = out / "fig8_training.csv"
    if f8.exists():
        rows = read_csv(f8)
        lines += ["## Fig. 8: follower training (MHA-MAPPO vs MAPPO)", "",
                  f"{FOLLOWER_TRAIN_OBSTACLES} dynamic obstacles, behind the shipped G-PPO leader, after a DAgger warm "
                  "start from F-ORCA; same curves as Fig. 7.", ""]
        for n in FOLLOWER_COUNTS:
            if (out / f"fig8_{n}_followers.png").exists():
                lines += [f"![Fig. 8, {n} followers]({image_prefix}fig8_{n}_followers.png)", ""]
        lines += _md_table(["method", "followers", "seeds", "episodes", "steps", "final success", "navigation time (s)",
                            "average reward", "wall time (s)"], _training_summary(rows)) + [""]
    f8s = out / "fig8_shipped_training.csv"
    if f8s.exists():
        rows = read_csv(f8s)
        lines += ["### Fig. 8(d) at the shipped models' scale", "",
                  "The training histories of the shipped 6-follower models (one seed each, the same stages for both; "
                  "the commands are in the sidecars' `lineage`). Where there are several stages, the jumps in the "
                  "curves are the stage changes.", ""]
        if (out / "fig8_shipped_6_followers.png").exists():
            lines += [f"![Fig. 8(d), shipped]({image_prefix}fig8_shipped_6_followers.png)", ""]
        lines += _md_table(["method", "followers", "seeds", "episodes", "steps", "final success", "navigation time (s)",
                            "average reward", "wall time (s)"], _training_summary(rows)) + [""]
    for name in ("fig9_leader", "fig9_follower_models", "fig9_follower_methods"):
        if (out / f"{name}.csv").exists():
            if name == "fig9_leader":
                f9 = man.get("fig9", {})
                lines += ["## Fig. 9: success rate and navigation time against dynamic obstacles", "",
                          f"Deterministic policies on fresh seeds ({f9.get('models', 'shipped')} models); followers "
                          "behind the shipped G-PPO leader.", ""]
            rows = read_csv(out / f"{name}.csv")
            if (out / f"{name}.png").exists():
                lines += [f"![{name}]({image_prefix}{name}.png)", ""]
            md = (out / f"{name}.md").read_text() if (out / f"{name}.md").exists() else fig9_markdown(rows, name)
            lines += [md.replace("### ", "#### ", 1), ""]
    ros = [(p, man["parts"][p]) for p in ("fig10", "fig11", "fig12") if p in man.get("parts", {})
           and "folder" in man["parts"][p]]
    if ros:
        lines += ["## Figs. 10-12: scripted scenarios over ROS 2", "",
                  "sim_node, leader_node and one follower_node per follower as processes (shipped models), "
                  "recorded to an MCAP bag; the figures are drawn from the bag.", ""]
        for p, info in ros:
            folder = info["folder"]
            if info.get("status") != "ok":
                lines += [f"- {p} ({info.get('scenario')}): skipped, see below", ""]
                continue
            sp = out / folder / "summary.json"
            s = json.loads(sp.read_text()) if sp.exists() else {}
            lines.append(f"### {info.get('about', p)}")
            lines.append("")
            lines.append(f"Outcome **{s.get('outcome')}** after {_fmt(s.get('time_s'), 1)} s; final formation error "
                         + ", ".join(f"{x:.2f}" for x in s.get("final_follower_error_m", [])) + " m"
                         + (" at " + ", ".join(f"{x:.2f}" for x in s["final_follower_speed_mps"]) + " m/s"
                            if s.get("final_follower_speed_mps") else "") + "; min clearance "
                         f"followers {_fmt(min(s.get('min_clearance_followers_m') or [float('nan')]), 1)} m; "
                         f"leader policy `{info.get('leader_policy')}`, followers `{info.get('follower_policy')}`; "
                         f"bag `{folder}/bag`." + (" " + "; ".join(info.get("notes", [])) + "." if info.get("notes") else ""))
            lines.append("")
            png = f"{folder}/{s.get('scenario', info['scenario'])}.png"
            if (out / png).exists():
                lines += [f"![{p}]({image_prefix}{png})", ""]
    lines += ranking_markdown(out)
    if man.get("skipped"):
        lines += ["## Skipped", ""] + [f"- {s['part']} {s['method']} ({s['kind']}): {s['reason']}" for s in man["skipped"]]
        lines.append("")
    return "\n".join(lines)


# the paper's claims (section 4.3): its method first, then the methods it claims to beat
PAPER_CLAIMS = (("fig9_leader", "gppo", ("sac", "ddpg", "apf", "dwa")),
                ("fig9_follower_methods", "mha_mappo", ("mappo", "forca", "fapf")))


def ranking_markdown(out: str | Path, obstacles: int = 10) -> list[str]:
    """Markdown lines ranking the Fig. 9 methods by success at ``obstacles`` dynamic obstacles and
    checking the paper's claims against them; computed from the CSVs, nothing typed in."""
    out = Path(out)
    lines: list[str] = []
    for name, ours, rivals in PAPER_CLAIMS:
        path = out / f"{name}.csv"
        if not path.exists():
            continue
        rows = [r for r in read_csv(path) if r.get("status") == "ok" and int(r["obstacles"]) == obstacles]
        if not rows:
            continue
        rate = {r["method"]: float(r["success_rate"]) for r in rows}
        label = {r["method"]: r["label"] for r in rows}
        order = sorted(rate, key=lambda m: -rate[m])
        if not lines:
            lines += [f"## Ranking at {obstacles} dynamic obstacles, and the paper's claims", ""]
        episodes = rows[0]["episodes"]
        lines.append(f"{'Leaders' if name == 'fig9_leader' else 'Followers (6)'}, success rate over {episodes} "
                     "episodes: " + " > ".join(f"{label[m]} {rate[m]:.3f}" for m in order) + ".")
        missing = [m for m in rivals if m not in rate]
        if ours not in rate or missing:
            lines.append(f"The paper's claim for {label.get(ours, ours)} cannot be checked: no result for "
                         + ", ".join([ours] * (ours not in rate) + missing) + ".")
        else:
            beaten = [m for m in rivals if rate[ours] > rate[m]]
            not_beaten = [m for m in rivals if rate[ours] <= rate[m]]
            verdict = "holds" if not not_beaten else "does not hold"
            lines.append(f"The paper's claim that {label[ours]} beats " + ", ".join(label[m] for m in rivals)
                         + f" {verdict} here: it beats " + (", ".join(label[m] for m in beaten) or "none of them")
                         + ("" if not not_beaten else "; it does not beat " + ", ".join(label[m] for m in not_beaten))
                         + ".")
        lines.append("")
    return lines


def write_results(out: str | Path, results_md: str | Path) -> Path:
    """``docs/results.md`` from a benchmark folder: the figures are copied to
    ``<results_md's folder>/figures/benchmark/`` and linked from there. Blocks of the page before
    marked as kept (``<!-- kept -->`` ... ``<!-- /kept -->``) are put back where they stood."""
    out, results_md = Path(out), Path(results_md)
    if not (out / "manifest.json").exists():
        raise BenchmarkError(f"--out {str(out)!r} holds no manifest.json: run `usv-formation benchmark --out {out}` first")
    figs = results_md.parent / "figures" / "benchmark"
    figs.mkdir(parents=True, exist_ok=True)
    for png in sorted(out.glob("*.png")) + sorted(out.glob("fig1[0-2]_*/*.png")):
        dest = figs / png.relative_to(out)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(png, dest)
    prefix = os.path.relpath(figs, results_md.parent) + "/"
    text = render_markdown(out, image_prefix=prefix, title="Results: the paper's comparisons (Figs. 7-12)")
    if results_md.exists():  # the hand-written parts of the page before (analysis/kept_blocks.py)
        try:
            kept = read_kept(results_md.read_text(), str(results_md))
            text = merge_kept(text, kept, str(results_md))
        except KeptBlockError as exc:
            raise BenchmarkError(str(exc)) from None
    results_md.parent.mkdir(parents=True, exist_ok=True)
    results_md.write_text(text.rstrip("\n") + "\n")
    return results_md
