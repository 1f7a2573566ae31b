#!/usr/bin/env bash
# The speed/accuracy sweep (issue 7) on the GPU: one process per scene, JSON rows in $OUT
# (charts are drawn afterwards with `gfem bench tradeoff --from-json`, where matplotlib is).
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu_tradeoff.txt"
for scene in ${SCENES:-hanging_sphere cantilever block}; do
  echo "=== tradeoff $scene" | tee -a "$OUT/log_tradeoff.txt"
  timeout "${SCENE_TIMEOUT:-180}" python3 -m gfem_app.bench tradeoff --scene "$scene" --device cuda \
    --out "$OUT/tradeoff_${scene}_gpu.json" 2>&1 | grep -v "^Module" | grep "\[gfem\]" | tee -a "$OUT/log_tradeoff.txt"
done
