#!/usr/bin/env bash
# Train the shipped follower models of one algorithm from scratch, stage by stage (the
# lineage in each sidecar): 6 followers in three stages (DAgger from F-ORCA + 800 k steps at
# 5 obstacles; 800 k at 10; 800 k at 5 with lr 1e-4), then 2, 3 and 4 followers for 150 k
# steps each from the 6-follower actor. Usage: bash scripts/train_followers.sh mha_mappo|mappo OUTDIR
# One torch and one numba thread per run (deterministic under the seed). Each stage's
# checkpoint and sidecar stay in OUTDIR/stage*/; a stage whose checkpoint exists is skipped,
# so an interrupted run goes on where it stopped.
set -euo pipefail
algo="${1:?algorithm: mha_mappo or mappo}"
out="${2:?output directory}"
case "$algo" in mha_mappo|mappo) ;; *) echo "algorithm must be mha_mappo or mappo, got '$algo'" >&2; exit 2;; esac
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1
uf="${USV_FORMATION:-usv-formation}"
mkdir -p "$out"/stage1 "$out"/stage3
s1="$out/stage1/${algo}_6.pt"; s3="$out/stage3/${algo}_6.pt"
run() { echo "[train_followers] $*"; "$uf" "$@"; }
if [ ! -f "$out/stage1/done" ]; then
  run train followers --algorithm "$algo" --followers 6 --obstacles 5 --steps 800000 --out "$s1"
  run train followers --algorithm "$algo" --followers 6 --obstacles 10 --steps 1600000 --resume "$s1" --out "$s1"
  touch "$out/stage1/done"
fi
if [ ! -f "$out/stage3/done" ]; then
  for x in pt json train_state.pt history.json; do [ -f "${s1%.pt}.$x" ] && cp "${s1%.pt}.$x" "${s3%.pt}.$x"; done
  run train followers --algorithm "$algo" --followers 6 --obstacles 5 --steps 2400000 --lr 1e-4 --resume "$s3" --out "$s3"
  touch "$out/stage3/done"
fi
for n in 2 3 4; do
  f="$out/f$n/${algo}_$n.pt"
  [ -f "$f" ] && continue
  mkdir -p "$out/f$n"
  run train followers --algorithm "$algo" --followers "$n" --obstacles 5 --steps 150000 --init "$s3" --out "$f"
done
echo "[train_followers] done: $s3 and $out/f{2,3,4}/"
