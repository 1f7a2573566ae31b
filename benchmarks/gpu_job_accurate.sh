#!/usr/bin/env bash
# Issue 16 on the GPU: the captured accurate step (device Cholesky + device stop tests) checked
# against the CPU and timed at 35k and 160k tets against the paper's cycle and block-Jacobi PCG,
# every row measured against the converged solve in the same run. PART selects a piece (one
# device call each, <= 10 min): "tests", "scale35", "scale160". The interactive step (palpate,
# cut, tear; node defaults) runs with the paper preset and with the pcg preset at 35k.
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu_accurate_$PART.txt"
CONFIGS=mg,mg_pcg2,mg_pcg4,mg_pcg6,mg_pcg6_newton,pcg50,pcg200
case "$PART" in
  tests)
    python3 -m benchmarks.dense_cholesky --device cuda --counts 50,100,200 --out "$OUT/dense_cholesky_gpu.json" 2>&1 | grep -v "^Module" | tail -n 5
    GFEM_TEST_DEVICE=cuda timeout 300 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py tests/test_mg_pcg.py 2>&1 \
      | grep -v "^Module\|^\[gfem\]" | tail -n 30 | tee "$OUT/pytest_cuda.txt"
    timeout 120 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 5k --configs "$CONFIGS" --steps 10 \
      --device cuda --out "$OUT/onestep_5k_gpu.json" 2>&1 | grep -v "^Module" | tail -n 12
    ;;
  scale35)
    timeout 280 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 35k --configs "$CONFIGS" --steps 10 \
      --reference mg_pcg_converged --device cuda --out "$OUT/onestep_35k_gpu.json" 2>&1 | grep -v "^Module" | tail -n 12
    for preset in paper pcg; do
      timeout 100 python3 -m gfem_app.bench interactive --resolution 35k --preset $preset --device cuda \
        --out "$OUT/interactive_35k_${preset}_gpu.json" 2>&1 | grep -v "^Module" | tail -n 6
    done
    timeout 200 python3 -m gfem_app.bench onestep --scenes block --resolution 35k --configs mg,mg_pcg4,mg_pcg6,mg_pcg6_newton,pcg50 --steps 10 \
      --reference mg_pcg_converged --device cuda --out "$OUT/onestep_block35k_gpu.json" 2>&1 | grep -v "^Module" | tail -n 10
    ;;
  scale160)
    timeout 420 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 160k --configs "$CONFIGS" --steps 10 \
      --reference mg_pcg_converged --device cuda --out "$OUT/onestep_160k_gpu.json" 2>&1 | grep -v "^Module" | tail -n 12
    timeout 150 python3 -m pytest -q -p no:cacheprovider tests/test_solver.py tests/test_contact.py -k cuda 2>&1 \
      | grep -v "^Module\|^\[gfem\]" | tail -n 15 | tee "$OUT/pytest_cuda_vs_cpu.txt"
    ;;
esac
