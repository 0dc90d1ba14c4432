"""Copy the follower models made by ``scripts/train_followers.sh`` into ``usv_formation/models``.

    python scripts/ship_follower_models.py ALGORITHM TRAIN_DIR [EVAL_DIR]
    python scripts/ship_follower_models.py --one-command ALGORITHM FOLLOWERS RUN.pt [EVAL.json]
    python scripts/ship_follower_models.py --stages ALGORITHM FOLLOWERS EVAL.json STAGE1.pt ... STAGEk.pt
    python scripts/ship_follower_models.py --on-shipped ALGORITHM FOLLOWERS EVAL.json RUN1.pt ... RUNk.pt
    python scripts/ship_follower_models.py --from-shipped ALGORITHM FOLLOWERS BASE EVAL.json RUN1.pt ... RUNk.pt

The fifth form is the fourth with another shipped model as the start: RUN1 is a ``--init`` of
``ALGORITHM_BASE_followers.pt`` (e.g. the 6-follower model for a 3-follower run: the actor,
which does not depend on the follower count, and the critic where its shapes fit). The
lineage is that model's, then the new runs.

The fourth form ships runs that go on from the model shipped now: RUN1 is a ``--init`` of the
shipped weights (actor and critic, a fresh optimiser and counters), each later run a
``--resume`` of a copy of the one before. The lineage is the shipped one (with the sha256 of
the weights RUN1 started from) followed by the new runs.

The third form ships the last of a chain of ``usv-formation train followers`` runs, each one
``--resume`` of (a copy of) the one before: its lineage is every run's own command, steps and
wall time, read from each run's sidecar.

The second form ships one model that one ``usv-formation train followers`` command made (e.g.
the DAgger from the MPC teacher and MAPPO in one run): its lineage is that command, read from
the run's own sidecar (``reproduce``), and ``EVAL.json`` an ``evaluate --json`` of exactly
these weights.

``TRAIN_DIR`` is the script's output folder (``stage1/``..``stage6/`` the 6-follower model's
six runs, ``stage6/`` the model; ``f2/``..``f4/`` the 2-4 follower models where trained). The shipped sidecar is the training
run's own, plus ``lineage`` (each stage's command, steps and wall time, read from each run's
sidecar), ``reproduce`` (the one command that trains them all) and ``sha256`` of the weights.
With ``EVAL_DIR``, the evaluation JSON ``new_<algorithm>_<F>.json`` written by
``usv-formation evaluate --json`` for exactly these weights goes in as
``evaluation_<F>_followers`` (with the command that produced it).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usv_formation.core.observations import follower_feature_size  # noqa: E402
from usv_formation.learn.evaluate import sidecar_summary  # noqa: E402
from usv_formation.policies.checkpoints import sidecar_features  # noqa: E402
MODELS = ROOT / "usv_formation" / "models"


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _stage(k: int, side: dict, steps: int, wall: float, note: str) -> dict:
    """One lineage entry from a training run's sidecar (its own command and config)."""
    if not side.get("reproduce"):
        raise SystemExit(f"stage {k}: its sidecar records no 'reproduce' command: it was not made by the CLI")
    c = side["config"]
    return {"stage": k, "command": side["reproduce"], "steps": int(steps), "train_wall_s": round(float(wall), 1),
            "obstacles": c["n_dynamic_obstacles"], "actor_lr": c["actor_lr"],
            "gather_fraction": c.get("gather_fraction", 0.0), "static_fraction": c.get("static_fraction", 0.0),
            "gamma": c["gamma"], "reward_overrides": c.get("reward_overrides", {}),
            "bootstrap_timeouts": c.get("bootstrap_timeouts", False),
            **({"park_error": c["park_error"], "park_speed": c.get("park_speed", 0.2)} if c.get("park_error") else {}),
            "note": note}


def ship(algo: str, train: Path, evals: Path | None) -> None:
    """The models of one ``scripts/train_followers.sh ALGORITHM TRAIN_DIR``: the 6-follower model
    of stage 6 (stages 1-3 are resumes of one run, stages 4-6 fine-tunes by ``--init``) and,
    where they were trained, the 2-4 follower models from stage 4."""
    reproduce = f"bash scripts/train_followers.sh {algo} {train}"
    sides = [json.loads((train / f"stage{k}" / f"{algo}_6.json").read_text()) for k in (1, 2, 3, 4)]
    notes = ["DAgger from the MPC teacher, then MAPPO (train_wall_s: the MAPPO part)",
             "resumed (weights, optimiser, counters) from a copy of the stage before",
             "resumed (weights, optimiser, counters) from a copy of the stage before",
             "fine-tuned (--init) from stage 3: its actor and critic, a fresh optimiser and counters"]
    lineage, s0, w0 = [], 0, 0.0
    for k, (side, note) in enumerate(zip(sides[:3], notes), start=1):  # cumulative counters over the resumes
        if side["steps"] <= s0:
            raise SystemExit(f"stage {k}: {side['steps']} steps, not more than the stage before ({s0}): not its resume")
        lineage.append(_stage(k, side, side["steps"] - s0, float(side["train_wall_s"]) - w0, note))
        s0, w0 = side["steps"], float(side["train_wall_s"])
    lineage.append(_stage(4, sides[3], sides[3]["steps"], sides[3]["train_wall_s"], notes[3]))
    base = list(lineage)  # the 2-4 follower models start from stage 4
    five = json.loads((train / "stage5" / f"{algo}_6.json").read_text())
    lineage.append(_stage(5, five, five["steps"], five["train_wall_s"],
                          "fine-tuned (--init) from stage 4 with gatherings that end parked (--park-error)"))
    six = json.loads((train / "stage6" / f"{algo}_6.json").read_text())
    lineage.append(_stage(6, six, six["steps"], six["train_wall_s"],
                          "fine-tuned (--init) from stage 5, its recipe with a success reward of 1000"))
    models = {6: (train / "stage6" / f"{algo}_6.pt", lineage)}
    for n in (2, 3, 4):
        p = train / f"f{n}" / f"{algo}_{n}.pt"
        if not p.is_file():
            continue
        side = json.loads(p.with_suffix(".json").read_text())
        models[n] = (p, base + [_stage(5, side, side["steps"], side["train_wall_s"],
                                          f"{n} followers started (--init) from stage 4: its actor, its critic where "
                                          "the shapes fit, a fresh optimiser and counters")])
    for n, (src, lin) in models.items():
        dst, meta = _copy_in(algo, n, src)
        meta["lineage"] = lin
        meta["reproduce"] = reproduce
        meta.pop("earlier_attempts", None)
        for k in [k for k in meta if k.startswith("evaluation_")]:
            meta.pop(k)
        ev = evals / f"new_{algo}_{n}.json" if evals else None
        if ev is not None and ev.exists():
            meta[f"evaluation_{n}_followers"] = _evaluation(algo, n, src, ev, meta["sha256"])
        dst.with_suffix(".json").write_text(json.dumps(meta, indent=2))
        print(f"shipped {dst} ({meta['sha256'][:12]})")


def _evaluation(algo: str, n: int, src: Path, ev: Path, digest: str) -> dict:
    rows = json.loads(ev.read_text())
    if any(Path(r["model"]).resolve() != src.resolve() for r in rows):
        raise SystemExit(f"{ev} evaluated another model")
    return {"command": (f"usv-formation evaluate --policy {algo} --followers {n} --obstacles "
                        f"{','.join(str(r['obstacles']) for r in rows)} --episodes {rows[0]['episodes']} "
                        f"--seed {rows[0]['seed']} --model {src} --json {ev}"),
            "note": f"evaluated on the training output before the copy (same sha256 {digest[:12]})",
            "deterministic": True, "leader": rows[0]["leader"],
            "per_obstacle_count": {str(r["obstacles"]): sidecar_summary(r) for r in rows}}


def _copy_in(algo: str, n: int, src: Path) -> tuple[Path, dict]:
    """Copy the weights (and the training history) of ``src`` into the package; returns the
    destination and the run's sidecar with the observation described and the copy's sha256."""
    dst = MODELS / f"{algo}_{n}_followers.pt"
    shutil.copyfile(src, dst)
    if src.with_suffix(".history.json").exists():
        shutil.copyfile(src.with_suffix(".history.json"), dst.with_suffix(".history.json"))
    meta = json.loads(src.with_suffix(".json").read_text())
    features = sidecar_features(meta)
    meta["observation"] = (f"{follower_feature_size(features)} features per follower ({features!r}) from its senses only "
                           "(usv_formation/core/observations.py; ORCA's v_new from the own lidar returns, "
                           "core/scan_orca.py)")
    meta["sha256"] = sha256(dst)
    return dst, meta


def ship_one(algo: str, n: int, src: Path, ev: Path | None) -> None:
    cmd = json.loads(src.with_suffix(".json").read_text()).get("reproduce")
    if not cmd:
        raise SystemExit(f"{src.with_suffix('.json')} records no 'reproduce' command: it was not made by the CLI")
    dst, meta = _copy_in(algo, n, src)
    meta["lineage"] = [{"stage": 1, "command": cmd, "steps": meta.get("steps"),
                        "train_wall_s": round(float(meta.get("train_wall_s", 0.0)), 1),
                        "note": "one command: DAgger from the teacher, then MAPPO (train_wall_s: the MAPPO part)"}]
    for k in [k for k in meta if k.startswith("evaluation_")]:
        meta.pop(k)
    if ev is not None:
        meta[f"evaluation_{n}_followers"] = _evaluation(algo, n, src, ev, meta["sha256"])
    dst.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    print(f"shipped {dst} ({meta['sha256'][:12]})")


def ship_stages(algo: str, n: int, ev: Path, runs: list[Path], on_shipped: bool = False,
                base_followers: int | None = None) -> None:
    sides = [json.loads(r.with_suffix(".json").read_text()) for r in runs]
    lineage, s0, w0 = [], 0, 0.0
    base_note = ""
    base_n = n if base_followers is None else int(base_followers)
    if on_shipped:  # read the shipped model's lineage before the copy replaces it
        shipped = MODELS / f"{algo}_{base_n}_followers.pt"
        base = json.loads(shipped.with_suffix(".json").read_text())
        if sha256(shipped) != base.get("sha256"):
            raise SystemExit(f"{shipped} is not the weights its sidecar records")
        if f"--init {shipped.relative_to(ROOT)}" not in (sides[0].get("reproduce") or ""):
            raise SystemExit(f"{runs[0]} was not started with --init {shipped.relative_to(ROOT)}")
        lineage = list(base["lineage"])
        if base_n == n:
            base_note = (f"fine-tuned (--init) from the model shipped before it (sha256 {base['sha256']}, the stages above): "
                         "its actor and critic, a fresh optimiser and counters")
        else:
            base_note = (f"{n} followers started (--init) from the shipped {base_n}-follower model (sha256 "
                         f"{base['sha256']}, the stages above): its actor, its critic where the shapes fit, a fresh "
                         "optimiser and counters")
    for i, (r, side) in enumerate(zip(runs, sides)):
        k = len(lineage) + 1
        if not side.get("reproduce"):
            raise SystemExit(f"{r.with_suffix('.json')} records no 'reproduce' command: it was not made by the CLI")
        if side["steps"] <= s0:
            raise SystemExit(f"{r}: {side['steps']} steps, not more than the stage before ({s0}): not its resume")
        note = (base_note if i == 0 and on_shipped else
                "DAgger from the teacher, then MAPPO (train_wall_s: the MAPPO part)" if i == 0 else
                "resumed (weights, optimiser, counters) from a copy of the stage before")
        lineage.append(_stage(k, side, side["steps"] - s0, float(side["train_wall_s"]) - w0, note))
        s0, w0 = side["steps"], float(side["train_wall_s"])
    dst, meta = _copy_in(algo, n, runs[-1])
    meta["lineage"] = lineage
    for k in [k for k in meta if k.startswith("evaluation_")]:
        meta.pop(k)
    meta[f"evaluation_{n}_followers"] = _evaluation(algo, n, runs[-1], ev, meta["sha256"])
    dst.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    print(f"shipped {dst} ({meta['sha256'][:12]}), {len(lineage)} stages")


if __name__ == "__main__":
    if len(sys.argv) >= 7 and sys.argv[1] == "--stages" and sys.argv[2] in ("mha_mappo", "mappo"):
        ship_stages(sys.argv[2], int(sys.argv[3]), Path(sys.argv[4]), [Path(a) for a in sys.argv[5:]])
        raise SystemExit(0)
    if len(sys.argv) >= 6 and sys.argv[1] == "--on-shipped" and sys.argv[2] in ("mha_mappo", "mappo"):
        ship_stages(sys.argv[2], int(sys.argv[3]), Path(sys.argv[4]), [Path(a) for a in sys.argv[5:]], on_shipped=True)
        raise SystemExit(0)
    if len(sys.argv) >= 7 and sys.argv[1] == "--from-shipped" and sys.argv[2] in ("mha_mappo", "mappo"):
        ship_stages(sys.argv[2], int(sys.argv[3]), Path(sys.argv[5]), [Path(a) for a in sys.argv[6:]], on_shipped=True,
                    base_followers=int(sys.argv[4]))
        raise SystemExit(0)
    if len(sys.argv) >= 5 and sys.argv[1] == "--one-command" and sys.argv[2] in ("mha_mappo", "mappo"):
        ship_one(sys.argv[2], int(sys.argv[3]), Path(sys.argv[4]), Path(sys.argv[5]) if len(sys.argv) > 5 else None)
        raise SystemExit(0)
    if len(sys.argv) not in (3, 4) or sys.argv[1] not in ("mha_mappo", "mappo"):
        raise SystemExit(__doc__)
    ship(sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]) if len(sys.argv) == 4 else None)
