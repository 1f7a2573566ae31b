#!/usr/bin/env bash
# Everything one GPU run needs, in one command (see README "Benchmarks").
# Run on the GPU machine after `source .gpu/N/activate.sh`; results land in $OUT.
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-out}
mkdir -p "$OUT"
step() { echo "=== $*" | tee -a "$OUT/log.txt"; }
quiet() { grep -v "^Module" | tee -a "$OUT/log.txt"; }

step "device"
nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.max.sm --format=csv | tee "$OUT/gpu.txt"

step "CUDA-only tests (CI has no GPU): the captured CUDA-graph step against the CPU step"
# --noconftest: conftest precompiles every CPU kernel first, which these tests do not need.
timeout 300 python3 -m pytest --noconftest -p no:cacheprovider -q -rs tests/test_solver.py tests/test_contact.py -k cuda 2>&1 | tee "$OUT/pytest_cuda.txt" | quiet

step "where a step's time goes: phases and kernels (hanging_sphere)"
timeout 240 python3 -m benchmarks.profile_step --device cuda --resolutions "${RESOLUTIONS:-35k,160k}" \
  --grids 50/all,50/1000/all --repeats 100 --out "$OUT/profile_h100.json" 2>&1 | quiet

step "haptic path: pose -> wrench with the device contact solve (block 35k)"
timeout 180 python3 -m gfem_app.bench wrench --device cuda --resolution 35k --out "$OUT/bench_wrench_h100.json" \
  --markdown "$OUT/bench_wrench_h100.md" 2>&1 | quiet

step "node step settings on the block (palpation, no reference)"
timeout 120 python3 -m benchmarks.palpation --device cuda --resolution 35k --no-reference --out "$OUT/palpation_35k_h100" 2>&1 | quiet
step "done"
