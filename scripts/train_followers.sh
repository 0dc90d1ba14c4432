#!/usr/bin/env bash
# Train the shipped follower models of one algorithm from scratch, stage by stage: the
# commands of the `lineage` in each shipped sidecar (usv_formation/models/<algo>_<F>_followers.json),
# with this script's own paths.
#   6 followers: (1) DAgger from the MPC teacher + 800 k MAPPO steps at 5 obstacles;
#                (2) on to 1.6 M steps at 10 obstacles, lr 1.5e-4;
#                (3) on to 2.4 M steps with a quarter of gatherings (Fig. 10's task);
#                (4) 800 k steps fine-tuned from (3) at gamma 0.99 with the success reward and
#                    bootstrapped time-limit cuts;
#                (5) 800 k steps fine-tuned from (4), the recipe of (4), with the gatherings
#                    ending only once every follower is parked (--park-error 1.0);
#                (6) 800 k steps fine-tuned from (5), the recipe of (5) with a success
#                    reward of 1000 instead of 300.
#   2, 3, 4 followers: 800 k steps each fine-tuned from (4), the recipe of (4); mha_mappo's
#                3 followers with a fifth of the obstacles lying still (--static-fraction 0.2).
# Usage: bash scripts/train_followers.sh mha_mappo|mappo OUTDIR [6|all [TRAIN ARGS...]]
#   6: the 6-follower model only (OUTDIR/stage6/<algo>_6.pt);
#   all (default): then 2, 3 and 4.
#   TRAIN ARGS go to every stage's `train followers` (e.g. --features lidar_orca_motion_fellows
#   to train the whole lineage on other features); give the same ones again to resume.
# One torch and one numba thread per run (deterministic under the seed). Each stage's
# checkpoint and sidecar stay in OUTDIR/stage*/ and OUTDIR/f*/; a stage whose checkpoint is
# done is skipped, so an interrupted run goes on where it stopped: stages 2 and 3 from their
# last checkpoint (every 20 iterations), stage 1 from its last checkpoint once MAPPO began
# (the DAgger part starts over), stages 4, 5 and the smaller formations from their start.
# OUTDIR/times.tsv gets each stage's wall time.
set -euo pipefail
algo="${1:?algorithm: mha_mappo or mappo}"
out="${2:?output directory}"
which="${3:-all}"
shift $(( $# < 3 ? $# : 3 ))
more=("$@")   # the extra arguments for every stage
case "$algo" in mha_mappo|mappo) ;; *) echo "algorithm must be mha_mappo or mappo, got '$algo'" >&2; exit 2;; esac
case "$which" in 6|all) ;; *) echo "third argument must be 6 or all, got '$which'" >&2; exit 2;; esac
export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1
uf="${USV_FORMATION:-usv-formation}"
mkdir -p "$out"/stage1 "$out"/stage2 "$out"/stage3 "$out"/stage4
s1="$out/stage1/${algo}_6.pt"; s2="$out/stage2/${algo}_6.pt"; s3="$out/stage3/${algo}_6.pt"; s4="$out/stage4/${algo}_6.pt"
# the recipe of stage 4 and of the smaller formations (docs/followers.md, "A longer horizon")
fine=(--obstacles 10 --steps 800000 --lr 1.5e-4 --gamma 0.99 --success-reward 300 --bootstrap-timeouts --gather-fraction 0.25)
stage() {  # stage NAME DONEFILE ARGS...: run `usv-formation train followers ARGS` unless DONEFILE exists
  local name="$1" done="$2"; shift 2
  [ -f "$done" ] && { echo "[train_followers] $name: done before, skipped"; return; }
  echo "[train_followers] $name: $uf train followers $* ${more[*]+${more[*]}}"
  local t0; t0=$(date +%s)
  "$uf" train followers "$@" ${more[@]+"${more[@]}"}
  touch "$done"
  printf '%s\t%s\n' "$name" "$(( $(date +%s) - t0 ))" >> "$out/times.tsv"
}
copy_stage() {  # the checkpoint, its sidecar, optimiser state and history, for a --resume of a copy
  for x in pt json train_state.pt history.json; do [ -f "${1%.pt}.$x" ] && cp "${1%.pt}.$x" "${2%.pt}.$x"; done; return 0
}
r1=(); [ -f "$s1" ] && r1=(--resume "$s1")
stage stage1 "$out/stage1/done" --algorithm "$algo" --followers 6 --obstacles 5 --teacher mpc --pretrain 6 \
  --steps 800000 "${r1[@]}" --out "$s1"
[ -f "$out/stage2/done" ] || [ -f "$s2" ] || copy_stage "$s1" "$s2"
stage stage2 "$out/stage2/done" --algorithm "$algo" --followers 6 --obstacles 10 --teacher mpc --pretrain 6 \
  --steps 1600000 --lr 1.5e-4 \
  --resume "$s2" --out "$s2"
[ -f "$out/stage3/done" ] || [ -f "$s3" ] || copy_stage "$s2" "$s3"
stage stage3 "$out/stage3/done" --algorithm "$algo" --followers 6 --obstacles 10 --teacher mpc --pretrain 6 \
  --steps 2400000 --lr 1.5e-4 \
  --gather-fraction 0.25 --resume "$s3" --out "$s3"
stage stage4 "$out/stage4/done" --algorithm "$algo" --followers 6 "${fine[@]}" --init "$s3" --out "$s4"
mkdir -p "$out/stage5" "$out/stage6"; s5="$out/stage5/${algo}_6.pt"; six="$out/stage6/${algo}_6.pt"
stage stage5 "$out/stage5/done" --algorithm "$algo" --followers 6 "${fine[@]}" --park-error 1.0 --park-speed 0.2 \
  --init "$s4" --out "$s5"
# (6): the recipe of (5) with the success reward at 1000 (docs/followers.md, "A larger success reward")
stage stage6 "$out/stage6/done" --algorithm "$algo" --followers 6 --obstacles 10 --steps 800000 --lr 1.5e-4 \
  --gamma 0.99 --success-reward 1000 --bootstrap-timeouts --gather-fraction 0.25 --park-error 1.0 --park-speed 0.2 \
  --init "$s5" --out "$six"
if [ "$which" = all ]; then
  for n in 2 3 4; do
    extra=()
    [ "$algo" = mha_mappo ] && [ "$n" = 3 ] && extra=(--static-fraction 0.2)
    mkdir -p "$out/f$n"
    stage "f$n" "$out/f$n/done" --algorithm "$algo" --followers "$n" "${fine[@]}" "${extra[@]}" --init "$s4" \
      --out "$out/f$n/${algo}_$n.pt"
  done
fi
echo "[train_followers] done: $six$([ "$which" = all ] && echo " and $out/f{2,3,4}/")"
awk -F'\t' '{t += $2; printf "[train_followers] %-7s %6d s\n", $1, $2} END {printf "[train_followers] total   %6d s (this and earlier invocations)\n", t}' "$out/times.tsv"
