#!/usr/bin/env bash
# Issues 16, 17 and 20 on the GPU: the accurate default (captured MG-PCG, device Cholesky, device
# stop tests) checked on cuda and timed at 35k and 160k tets against the paper's cycle,
# block-Jacobi PCG and newton's VBD, every row measured against the converged solve (Newton +
# MG-PCG to 1e-10 on the device) in the same run; the node's interactive step; the instruments'
# cost. PART selects one device call (<= 10 min each, most important first, so a call cut short
# by the device budget keeps what ran):
#   s1  the cuda tests (the device solve; the step, in contact and with a cut, against the CPU's), the coarse Cholesky (substitution against the inverse), where one MG-PCG
#       iteration's time goes (35k, 160k), one-step rows at 35k, the 160k hanging sphere against
#       PCG and VBD (trajectory chart), one-step rows at 160k
#   s2  cut and tear at 35k (the interactive step), trajectory charts at 35k (block press,
#       cantilever), the instruments' cost at 35k, the node's step by phase, the 35k hanging
#       sphere with VBD
#   s4  cut and tear at 160k (the interactive step; palpate ran on 2026-12-22)
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu_accurate_$PART.txt"
quiet() { grep -v "^Module\|^\[gfem\]   " ; }
# The VBD peer: newton's sources (tests and examples left out), carried as .gpu/newton/newton.tar.xz.
if [ -f .gpu/newton/newton.tar.xz ] && [ -d /tmp/site ] && [ ! -d /tmp/site/newton ]; then tar xJf .gpu/newton/newton.tar.xz -C /tmp/site; fi
VBD=$(python3 -c "import newton" 2>/dev/null && echo ",vbd10,vbd40")
case "$PART" in
  s1)
    GFEM_TEST_DEVICE=cuda timeout 60 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py 2>&1 \
      | quiet | tail -n 25 | tee "$OUT/pytest_cuda.txt"
    timeout 120 python3 -m pytest -q -p no:cacheprovider tests/test_solver.py tests/test_contact.py -k cuda 2>&1 \
      | quiet | tail -n 15 | tee "$OUT/pytest_cuda_vs_cpu.txt"
    timeout 40 python3 -m benchmarks.dense_cholesky --device cuda --counts 50,200 --out "$OUT/dense_cholesky_gpu.json" 2>&1 | quiet | tail -n 8
    timeout 70 python3 -m benchmarks.profile_step --device cuda --resolutions 35k,160k --grids 50/all --preset accurate \
      --repeats 30 --out "$OUT/profile_accurate_gpu.json" 2>&1 | quiet | tail -n 3 | cut -c 1-600
    timeout 130 python3 -m gfem_app.bench onestep --scenes hanging_sphere,block --resolution 35k \
      --configs mg,mg_accurate,mg_pcg2,mg_pcg4,pcg50,pcg200 --steps 10 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 16
    timeout 200 python3 -m gfem_app.bench tradeoff --scene hanging_sphere --resolution 160k --steps 20 --reference mg_pcg_converged \
      --configs mg,mg_accurate,mg_pcg2,mg_pcg4,pcg50,pcg200$VBD --device cuda --out "$OUT/tradeoff_hanging_sphere_160k_gpu.json" \
      --csv "$OUT/tradeoff_hanging_sphere_160k_gpu.csv" --png "$OUT/tradeoff_hanging_sphere_160k_gpu.png" \
      --markdown "$OUT/tradeoff_hanging_sphere_160k_gpu.md" 2>&1 | quiet | tail -n 11
    timeout 120 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 160k \
      --configs mg,mg_accurate,mg_pcg2,pcg50,pcg200 --steps 10 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_160k_gpu.json" --markdown "$OUT/onestep_160k_gpu.md" 2>&1 | quiet | tail -n 8
    ;;
  s2)
    # cut and tear at 35k ran past 100 s on the H200 (each scenario also runs its converged reference)
    timeout 240 python3 -m gfem_app.bench interactive --scenarios cut,tear --resolution 35k --device cuda \
      --out "$OUT/interactive_35k_gpu.json" --markdown "$OUT/interactive_35k_gpu.md" --png "$OUT/interactive_35k_gpu.png" 2>&1 | quiet | tail -n 8
    for scene in block cantilever; do
      timeout 70 python3 -m gfem_app.bench tradeoff --scene $scene --resolution 35k --steps 20 --reference mg_pcg_converged \
        --configs mg,mg_accurate,mg_pcg2,pcg50,pcg200 --device cuda --out "$OUT/tradeoff_${scene}_35k_gpu.json" \
        --csv "$OUT/tradeoff_${scene}_35k_gpu.csv" --png "$OUT/tradeoff_${scene}_35k_gpu.png" \
        --markdown "$OUT/tradeoff_${scene}_35k_gpu.md" 2>&1 | quiet | tail -n 8
    done
    timeout 60 python3 -m benchmarks.instrument_cost --resolution 35k --device cuda --steps 40 --rounds 1 --out "$OUT/instrument_cost_35k_gpu.json" 2>&1 | quiet | tail -n 8
    for res in 35k 160k; do
      timeout 40 python3 -m benchmarks.profile_node_step --device cuda --resolution $res --out "$OUT/node_step_${res}_gpu.json" 2>&1 | quiet | tail -n 3
    done
    timeout 90 python3 -m gfem_app.bench tradeoff --scene hanging_sphere --resolution 35k --steps 20 \
      --reference mg_pcg_converged --configs mg,mg_accurate,mg_pcg2,pcg50,pcg200$VBD --device cuda --out "$OUT/tradeoff_hanging_sphere_35k_gpu.json" \
      --csv "$OUT/tradeoff_hanging_sphere_35k_gpu.csv" --png "$OUT/tradeoff_hanging_sphere_35k_gpu.png" \
      --markdown "$OUT/tradeoff_hanging_sphere_35k_gpu.md" 2>&1 | quiet | tail -n 8
    ;;
  s4)  # cut and tear at 160k: more than 280 s on the H200, a call of their own
    timeout 590 python3 -m gfem_app.bench interactive --scenarios tear,cut --resolution 160k --device cuda \
      --out "$OUT/interactive_160k_gpu.json" --markdown "$OUT/interactive_160k_gpu.md" --png "$OUT/interactive_160k_gpu.png" 2>&1 | quiet | tail -n 8
    ;;
  s3)
    timeout 110 python3 -m gfem_app.bench onestep --scenes hanging_sphere,block --resolution 35k \
      --configs mg,mg_accurate,mg_pcg2,mg_pcg4_newton4,pcg50,pcg200 --steps 10 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 16
    timeout 100 python3 -m gfem_app.bench interactive --scenarios palpate,cut,tear --resolution 35k --device cuda \
      --out "$OUT/interactive_35k_gpu.json" --markdown "$OUT/interactive_35k_gpu.md" --png "$OUT/interactive_35k_gpu.png" 2>&1 | quiet | tail -n 8
    timeout 60 python3 -m benchmarks.free_fall --cells 18 --device cuda --out "$OUT/free_fall_35k_gpu.json" 2>&1 | quiet | tail -n 12
    ;;
esac
