"""Copy a SAC or DDPG leader into ``usv_formation/models/<algorithm>_leader.zip``.

    python scripts/ship_sb3_leader_model.py RUN.zip [--reproduce "usv-formation train leader ..."] [--note TEXT]

``RUN.zip`` is an SB3 leader written by ``usv-formation train leader --algorithm sac|ddpg`` or by
the benchmark's Fig. 7 race (``out/<bench>/fig7/<algorithm>_seed<k>.zip``); its ``.json``
sidecar, ``.history.json`` and ``.episodes.json`` come along, renamed. The shipped sidecar is the
run's plus ``sha256`` of the weights and ``shipped_from`` (the run's path, its own ``reproduce``
command and the sidecar it replaces, kept under ``replaced``). ``--reproduce`` sets the one
command a reader runs to train the model again, when the run came from the benchmark (whose
command trains every learner and seed). The fresh-seed evaluation goes in afterwards with
``usv-formation evaluate --policy <algorithm> --record-in-sidecar``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "usv_formation" / "models"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("--reproduce", default=None)
    ap.add_argument("--note", default=None)
    args = ap.parse_args(argv)
    run = args.run
    side = run.with_suffix(".json")
    if run.suffix != ".zip" or not run.exists() or not side.exists():
        raise SystemExit(f"{run}: need an SB3 .zip with its .json sidecar beside it")
    meta = json.loads(side.read_text())
    algorithm = str(meta.get("algorithm", "")).lower()
    if algorithm not in ("sac", "ddpg"):
        raise SystemExit(f"{side}: sidecar algorithm {meta.get('algorithm')!r}, expected 'SAC' or 'DDPG'")
    reproduce = args.reproduce or meta.get("reproduce")
    if not reproduce or not reproduce.startswith("usv-formation train leader"):
        raise SystemExit(f"{run}: its command is {meta.get('reproduce')!r}; give --reproduce "
                         "'usv-formation train leader --algorithm ...' (the one command that trains it)")
    dest = MODELS / f"{algorithm}_leader.zip"
    old = json.loads(dest.with_suffix(".json").read_text()) if dest.with_suffix(".json").exists() else None
    shipped = dict(meta)
    shipped.pop("evaluation", None)  # the run's evaluation, if any, was not on the shipped model's seeds
    shipped["reproduce"] = reproduce
    shipped["sha256"] = hashlib.sha256(run.read_bytes()).hexdigest()
    shipped["shipped_from"] = {"path": str(run), "made_by": meta.get("reproduce"),
                               "code_version": meta.get("code_version")}
    if args.note:
        shipped["note"] = args.note
    if old is not None:
        shipped["replaced"] = {k: old.get(k) for k in ("reproduce", "code_version", "steps", "episodes",
                                                       "train_wall_s", "evaluation", "sha256") if k in old}
    for suffix, key in ((".history.json", "history"), (".episodes.json", "episodes_file")):
        src = run.with_name(run.stem + suffix)
        if src.exists():
            shutil.copyfile(src, dest.with_name(dest.stem + suffix))
            shipped[key] = dest.stem + suffix
    shutil.copyfile(run, dest)
    dest.with_suffix(".json").write_text(json.dumps(shipped, indent=1) + "\n")
    print(f"shipped {run} -> {dest} (+ sidecar); now: usv-formation evaluate --policy {algorithm} "
          "--obstacles 1-10 --episodes 200 --seed S --record-in-sidecar")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
