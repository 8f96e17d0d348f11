#!/usr/bin/env bash
# Rebuild the bundled models from nothing (docs/models.md "The bundled models"):
# object set -> dataset -> five trainings in parallel (one thread each) -> export ->
# calibration. Every step is seeded and resumable: re-run the script after an interruption.
# Measured on the 2-core development machine: datagen 47-63 min, training ~50 min for
# cnf / cVAE / evaluators at once, then the lvm's two stages ~25 + ~25 min.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin}
DATA=${DATA:-data}
RUNS=${RUNS:-$DATA/runs}
MINUTES=${MINUTES:-50}          # wall-clock budget of each training
VOXEL=0.005                     # BPS voxel reduction [m], recorded in the manifests

$PY/ffhflow objects generate --out "$DATA/objects"
$PY/ffhflow datagen --objects "$DATA/objects" --out "$DATA/dataset" --splits train similar \
  --views 20 --grasps 100 --workers 2 --limit 240

common=(--data "$DATA/dataset" --threads 1 --bps-voxel-size $VOXEL --max-minutes "$MINUTES")
# The first run builds the shared BPS cache; the others start once it exists.
# cnf and cVAE: the five-at-once build of 2026-12-17 (one thread each beside the others).
$PY/ffhflow train cnf --config configs/models/cnf_compact.json --out "$RUNS/cnf" \
  "${common[@]}" --steps 15000 --workers 2 > "$RUNS.cnf.log" 2>&1 &
until grep -q "train cnf" "$RUNS.cnf.log" 2>/dev/null; do sleep 5; done
$PY/ffhflow train cvae --config configs/models/cvae_compact.json --out "$RUNS/cvae" \
  "${common[@]}" --steps 15000 > "$RUNS.cvae.log" 2>&1 &
$PY/ffhflow train evaluator --config configs/models/evaluator_compact.json \
  --out "$RUNS/evaluator" "${common[@]}" --batch-size 2048 --steps 1500 --val-every 100 \
  > "$RUNS.evaluator.log" 2>&1 &
$PY/ffhflow train evaluator --config configs/models/evaluator_compact_joints.json \
  --out "$RUNS/evaluator_joints" "${common[@]}" --batch-size 2048 --steps 1500 --val-every 100 \
  > "$RUNS.evaluator_joints.log" 2>&1 &
wait
# The shipped lvm (ffhflow-lvm/3), after the others (it trained beside the evaluator only,
# so its 25-minute stage 1 gets past step 4,000), in two stages. Stage 1: lr 1e-4 over a
# 30,000-step cosine, batch 128; its validation NLL is best at step 4,000 and spikes after
# (the learning rate stays high), so it is stopped by time (it had reached step 6,393) and
# only best.pt is kept. Stage 2: a warm start from that best.pt at lr 5e-5, beta fixed at
# its final 0.1, 8,000 steps of cosine decay.
$PY/ffhflow train lvm --config configs/models/lvm_compact.json --out "$RUNS/lvm" \
  --data "$DATA/dataset" --threads 1 --bps-voxel-size $VOXEL --steps 30000 --batch-size 128 \
  --ckpt-every 1000 --max-minutes 25 > "$RUNS.lvm.log" 2>&1
$PY/ffhflow train lvm --config configs/models/lvm_compact_finetune.json --out "$RUNS/lvm_ft" \
  --data "$DATA/dataset" --threads 2 --bps-voxel-size $VOXEL --ckpt-every 500 \
  --init-from "$RUNS/lvm/best.pt" > "$RUNS.lvm_ft.log" 2>&1

# Export (evaluator inside each model), then the object-uncertainty calibration.
$PY/ffhflow export "$RUNS/lvm_ft/best.pt" --to model_store/ffhflow-lvm/3 \
  --evaluator "$RUNS/evaluator/best.pt" --epsilon 1.0
$PY/ffhflow export "$RUNS/cnf/best.pt" --to model_store/ffhflow-cnf/1 \
  --evaluator "$RUNS/evaluator/best.pt" --epsilon 0.8
$PY/ffhflow export "$RUNS/cvae/best.pt" --to model_store/ffhnet-cvae/1 \
  --evaluator "$RUNS/evaluator/best.pt"
$PY/ffhflow calibrate --model ffhflow-lvm --data "$DATA/dataset"
$PY/ffhflow calibrate --model ffhflow-cnf --data "$DATA/dataset"
# ε: `ffhflow eval-sim choose-epsilon` on a benchmark run (docs/evaluation.md).

# ffhflow-lvm/4 = lvm/3's flows + an evaluator that also saw lvm/3's own samples
# (docs/data.md "On-policy data"): lvm/3 samples 100 grasps on each of 4 views of the first
# 100 train objects, the collision-free ones are simulated; the evaluator retrains on the
# heuristic dataset plus these grasps, and replaces lvm/3's evaluator in a new version.
$PY/ffhflow datagen --objects "$DATA/objects" --out "$DATA/onpolicy_lvm3" --splits train \
  --limit 100 --views 4 --workers 2 --sampler-model ffhflow-lvm@3 --samples-per-view 100
$PY/ffhflow train evaluator --config configs/models/evaluator_compact.json \
  --out "$RUNS/evaluator_op" --data "$DATA/dataset" --extra-grasps "$DATA/onpolicy_lvm3" \
  --threads 2 --bps-voxel-size $VOXEL --batch-size 2048 --steps 1500 --val-every 100 \
  > "$RUNS.evaluator_op.log" 2>&1
$PY/ffhflow export "$RUNS/evaluator_op/best.pt" --to model_store/ffhflow-lvm/4 \
  --generator-from model_store/ffhflow-lvm/3
# then ε for lvm/4 from its benchmark run (docs/evaluation.md, "ffhflow-lvm/4").

# ffhflow-lvm/7 (the default) = lvm/4's files with the Grasp Flow sampled at temperature 0.5,
# chosen on similar from a benchmark sweep (docs/evaluation.md, "Sampling temperature"); its
# view uncertainty is recalibrated (colder samples are denser), ε confirmed on similar.
$PY/ffhflow eval-sim temperature --model ffhflow-lvm@4 --to 7 --grasp-temperature 0.5
$PY/ffhflow calibrate --model ffhflow-lvm --version 7 --data "$DATA/dataset"
# then `ffhflow eval-sim choose-epsilon results/eval_v7_t20.json.gz --model ffhflow-lvm@7`.
