#!/usr/bin/env bash
# Everything the H100 run needs, in one command (see README "GPU benchmarks").
# Run on the GPU machine after `source .gpu/3/activate.sh`; results land in $OUT.
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-out}
mkdir -p "$OUT"
step() { echo "=== $*" | tee -a "$OUT/log.txt"; }

step "device"
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"

step "correctness: CUDA-graph step equals the CPU step"
python3 -m pytest -q -x -p no:cacheprovider tests/test_solver.py -k cuda 2>&1 | tail -5 | tee -a "$OUT/log.txt"

step "bench step on cuda"
python3 -m gfem_sim.cli bench step --device cuda --resolutions "${RESOLUTIONS:-35k,160k}" --grids 50/all,50/1000/all \
  --steps "${STEPS:-200}" --out "$OUT/bench_step_h100.json" --markdown "$OUT/bench_step_h100.md" 2>&1 | grep -v "^Module" | tee -a "$OUT/log.txt"

step "profile phases on cuda"
python3 -m benchmarks.profile_step --device cuda --resolutions "${RESOLUTIONS:-35k,160k}" --grids 50/all,50/1000/all \
  --out "$OUT/profile_h100.json" 2>&1 | grep -v "^Module" | tee -a "$OUT/log.txt"

step "fracture off / on, 0 / 10 / 1000 damaged edges"
python3 -m gfem_sim.cli bench fracture --device cuda --steps "${FSTEPS:-20}" --out "$OUT/bench_fracture_h100.json" \
  --markdown "$OUT/bench_fracture_h100.md" 2>&1 | grep -v "^Module" | tee -a "$OUT/log.txt"

step "cpu baseline on the same host (Warp cpu backend)"
python3 -m gfem_sim.cli bench step --device cpu --resolutions 35k --grids 50/all --steps 10 --warmup 2 \
  --out "$OUT/bench_step_cpu_h100_host.json" 2>&1 | grep -v "^Module" | tee -a "$OUT/log.txt"
step "done"
