"""Copy a G-PPO leader trained by the one command into ``usv_formation/models/gppo_leader.pt``.

    python scripts/ship_leader_model.py RUN.pt [RERUN.pt ...]

``RUN.pt`` is the output of ``usv-formation train leader ...`` (its ``.json`` sidecar, written by
training, holds the config, the command that made it, the code version and the wall time). The
shipped sidecar is that sidecar plus ``sha256`` of the weights, ``lineage`` (the one training
stage) and ``reruns``: the same command under other seeds (their sidecars' commands, wall times
and last-200 training success), so that a reader sees the seed spread. The fresh-seed
evaluation goes in afterwards with ``usv-formation evaluate --policy gppo --record-in-sidecar``
(calm and ``--disturbance verification``), which writes ``evaluation`` and
``evaluation_verification`` into the shipped sidecar.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "usv_formation" / "models" / "gppo_leader.pt"


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def summary(sidecar: dict) -> dict:
    return {"command": sidecar.get("reproduce"), "seed": sidecar["config"]["seed"], "steps": sidecar["steps"],
            "train_wall_s": round(sidecar["train_wall_s"], 1), "code_version": sidecar.get("code_version"),
            "training_success_rate_last_200": sidecar.get("training_success_rate_last_200")}


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    run, reruns = Path(argv[0]), [Path(p) for p in argv[1:]]
    for p in [run, *reruns]:
        if not p.with_suffix(".json").exists():
            raise SystemExit(f"{p}: no sidecar {p.with_suffix('.json')} (written next to the model by training)")
    meta = json.loads(run.with_suffix(".json").read_text())
    if meta.get("algorithm") != "G-PPO":
        raise SystemExit(f"{run}: sidecar algorithm {meta.get('algorithm')!r}, expected 'G-PPO'")
    if not meta.get("reproduce"):
        raise SystemExit(f"{run}: the sidecar has no 'reproduce' command (train with the usv-formation command)")
    meta["sha256"] = sha256(run)
    meta["lineage"] = [{"stage": 1, **summary(meta), "note": "from scratch, one command"}]
    meta["reruns"] = [summary(json.loads(p.with_suffix(".json").read_text())) for p in reruns]
    meta["total_steps"] = meta["steps"]
    meta["total_train_wall_s"] = meta["train_wall_s"]
    SHIPPED.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run, SHIPPED)
    SHIPPED.with_suffix(".json").write_text(json.dumps(meta, indent=2))
    hist = run.with_suffix(".history.json")
    if hist.exists():
        shutil.copyfile(hist, SHIPPED.with_suffix(".history.json"))
    print(f"shipped {run} as {SHIPPED} (+ .json, .history.json); now record its evaluation with "
          "usv-formation evaluate --policy gppo --record-in-sidecar")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
