#!/usr/bin/env bash
# Rebuild the bundled models from nothing (docs/models.md "The bundled models"):
# object set -> dataset -> five trainings in parallel (one thread each) -> export ->
# calibration. Every step is seeded and resumable: re-run the script after an interruption.
# Measured on the 2-core development machine: datagen ~45 min, training ~50 min.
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
$PY/ffhflow train lvm --config configs/models/lvm_compact.json --out "$RUNS/lvm" \
  "${common[@]}" --steps 8000 --workers 2 > "$RUNS.lvm.log" 2>&1 &
until grep -q "train lvm" "$RUNS.lvm.log" 2>/dev/null; do sleep 5; done
$PY/ffhflow train cnf --config configs/models/cnf_compact.json --out "$RUNS/cnf" \
  "${common[@]}" --steps 15000 > "$RUNS.cnf.log" 2>&1 &
$PY/ffhflow train cvae --config configs/models/cvae_compact.json --out "$RUNS/cvae" \
  "${common[@]}" --steps 15000 > "$RUNS.cvae.log" 2>&1 &
$PY/ffhflow train evaluator --config configs/models/evaluator_compact.json \
  --out "$RUNS/evaluator" "${common[@]}" --batch-size 2048 --steps 1500 --val-every 100 \
  > "$RUNS.evaluator.log" 2>&1 &
$PY/ffhflow train evaluator --config configs/models/evaluator_compact_joints.json \
  --out "$RUNS/evaluator_joints" "${common[@]}" --batch-size 2048 --steps 1500 --val-every 100 \
  > "$RUNS.evaluator_joints.log" 2>&1 &
wait
