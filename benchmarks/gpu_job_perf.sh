#!/usr/bin/env bash
# The step benchmark and kernel profile after a kernel change (see gpu_job.sh for the full job).
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-out}
mkdir -p "$OUT"
quiet() { grep -v "^Module" | tee -a "$OUT/log.txt"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
echo "=== bench step" | tee -a "$OUT/log.txt"
timeout 300 python3 -m gfem_sim.cli bench step --device cuda --resolutions 35k,160k --grids 50/all,50/1000/all \
  --steps 200 --out "$OUT/bench_step_gpu.json" --markdown "$OUT/bench_step_gpu.md" 2>&1 | quiet
echo "=== profile" | tee -a "$OUT/log.txt"
timeout 200 python3 -m benchmarks.profile_step --device cuda --resolutions 35k,160k --grids 50/all,50/1000/all \
  --repeats 100 --out "$OUT/profile_gpu.json" 2>&1 | grep -v "^Module" | tee "$OUT/profile_log.txt" | grep -o '"step_ms": [0-9.]*\|"grid": "[^"]*"\|"tet_count": [0-9]*' | paste - - - | tee -a "$OUT/log.txt"
