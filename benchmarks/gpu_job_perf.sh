#!/usr/bin/env bash
# The step benchmark (issue: foundation's step-rate targets) and the kernel profile, one process
# per resolution so that a timeout loses one table row, not all (see gpu_job.sh for the full job).
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-out}
mkdir -p "$OUT"
quiet() { grep -v "^Module" | grep -v "^\[gfem\]   " | tee -a "$OUT/log.txt"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
for res in 35k 160k; do
  echo "=== bench step $res" | tee -a "$OUT/log.txt"
  timeout "${STEP_TIMEOUT:-150}" python3 -m gfem_app.bench step --device cuda --resolutions $res --grids 50/all,50/1000/all \
    --steps 200 --out "$OUT/bench_step_gpu_$res.json" 2>&1 | quiet
done
[ "${PROFILE:-1}" = 1 ] || exit 0
echo "=== profile" | tee -a "$OUT/log.txt"
timeout "${PROFILE_TIMEOUT:-150}" python3 -m benchmarks.profile_step --device cuda --resolutions 35k,160k --grids 50/all,50/1000/all \
  --repeats 100 --out "$OUT/profile_gpu.json" 2>&1 | grep -v "^Module" > "$OUT/profile_log.txt"
