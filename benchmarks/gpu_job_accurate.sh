#!/usr/bin/env bash
# Issue 16 on the GPU: the captured accurate step (device Cholesky + device stop tests) checked
# on cuda and timed at 35k and 160k tets against the paper's cycle and block-Jacobi PCG, every
# row measured against the converged solve (Newton + MG-PCG to 1e-10 on the device) in the same
# run. PART selects a piece (one device call each, <= 10 min):
#   a   the cuda tests, the coarse Cholesky's cost, one-step errors at 35k (hanging sphere),
#       the trajectory/metric charts at 35k (block press, cantilever)
#   b   one-step errors at 160k (hanging sphere), then the CUDA-vs-CPU tests
#   c   the cuda tests, the coarse Cholesky, one-step errors at 35k and 160k, in one call
#   d   the cuda tests, the coarse Cholesky, a short 35k one-step set (about 3.5 min)
#   e   the default (preset accurate): cuda tests, one-step and trajectory rows at 35k
#   f   160k rows and `gfem bench interactive` at 35k
#   g   e and f's essentials in one call (about 8 min)
#   h   g without the interactive step, shorter (about 5 min)
#   s1  a session's first call (<= 10 min, most important first): cuda tests, one-step rows at 35k,
#       the 160k hanging sphere against PCG and VBD, the interactive step at 35k, free fall at
#       35k, one-step rows at 160k
#   s2  its second (<= 10 min): the interactive step at 160k, trajectory charts at 35k (block
#       press, cantilever), the node's step by phase, the instruments' cost, the coarse Cholesky
#   s3  what is left if time is (<= 4 min): VBD at 35k, the CUDA-vs-CPU tests
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-out}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu_accurate_$PART.txt"
CONFIGS=mg,mg_pcg2,mg_pcg4,mg_pcg6,mg_pcg6_newton,pcg50,pcg200
quiet() { grep -v "^Module\|^\[gfem\]   " ; }
# The VBD peer: newton's sources (tests and examples left out), carried as .gpu/newton/newton.tar.xz.
if [ -f .gpu/newton/newton.tar.xz ] && [ -d /tmp/site ] && [ ! -d /tmp/site/newton ]; then tar xJf .gpu/newton/newton.tar.xz -C /tmp/site; fi
VBD=$(python3 -c "import newton" 2>/dev/null && echo ",vbd10,vbd40")
case "$PART" in
  a)
    GFEM_TEST_DEVICE=cuda timeout 150 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py tests/test_mg_pcg.py 2>&1 \
      | quiet | tail -n 25 | tee "$OUT/pytest_cuda.txt"
    timeout 40 python3 -m benchmarks.dense_cholesky --device cuda --counts 50,100,200 --out "$OUT/dense_cholesky_gpu.json" 2>&1 | quiet | tail -n 7
    timeout 150 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 35k --configs "$CONFIGS" --steps 10 \
      --reference mg_pcg_converged --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 12
    for scene in block cantilever; do
      timeout 110 python3 -m gfem_app.bench tradeoff --scene $scene --resolution 35k --steps 20 --reference mg_pcg_converged \
        --configs mg,mg_pcg2,mg_pcg6,mg_pcg6_newton,pcg50,pcg200 --device cuda --out "$OUT/tradeoff_${scene}_35k_gpu.json" 2>&1 | quiet | tail -n 9
    done
    ;;
  b)
    timeout 400 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 160k --configs "$CONFIGS" --steps 10 \
      --reference mg_pcg_converged --device cuda --out "$OUT/onestep_160k_gpu.json" --markdown "$OUT/onestep_160k_gpu.md" 2>&1 | quiet | tail -n 12
    timeout 150 python3 -m pytest -q -p no:cacheprovider tests/test_solver.py tests/test_contact.py -k cuda 2>&1 \
      | quiet | tail -n 15 | tee "$OUT/pytest_cuda_vs_cpu.txt"
    ;;
  c)  # everything that matters most in one call (<= 8 min), for a short device budget
    GFEM_TEST_DEVICE=cuda timeout 60 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py 2>&1 \
      | quiet | tail -n 25 | tee "$OUT/pytest_cuda.txt"
    timeout 30 python3 -m benchmarks.dense_cholesky --device cuda --counts 50 --out "$OUT/dense_cholesky_gpu.json" 2>&1 | quiet | tail -n 5
    timeout 120 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 35k --configs mg,mg_pcg2,mg_pcg6,mg_pcg6_newton,pcg50,pcg200 \
      --steps 10 --reference mg_pcg_converged --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 10
    timeout 180 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 160k --configs mg,mg_pcg2,mg_pcg6,pcg200 \
      --steps 10 --reference mg_pcg_converged --device cuda --out "$OUT/onestep_160k_gpu.json" --markdown "$OUT/onestep_160k_gpu.md" 2>&1 | quiet | tail -n 8
    ;;
  d)  # the last minutes of a session's device time: correctness on cuda first, then one 35k row set
    GFEM_TEST_DEVICE=cuda timeout 70 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py 2>&1 \
      | quiet | tail -n 25 | tee "$OUT/pytest_cuda.txt"
    timeout 25 python3 -m benchmarks.dense_cholesky --device cuda --counts 50 --out "$OUT/dense_cholesky_gpu.json" 2>&1 | quiet | tail -n 3
    timeout 110 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 35k --configs mg,mg_pcg2,mg_pcg6,pcg50 \
      --steps 5 --reference mg_pcg_converged --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 8
    ;;
  e)  # issue 16's default (preset accurate) on cuda: tests, one-step and trajectory rows at 35k (<= 9 min)
    GFEM_TEST_DEVICE=cuda timeout 150 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py tests/test_mg_pcg.py \
      tests/test_default_solver.py 2>&1 | quiet | tail -n 25 | tee "$OUT/pytest_cuda.txt"
    timeout 30 python3 -m benchmarks.dense_cholesky --device cuda --counts 50 --out "$OUT/dense_cholesky_gpu.json" 2>&1 | quiet | tail -n 5
    timeout 130 python3 -m gfem_app.bench onestep --scenes hanging_sphere,block --resolution 35k \
      --configs mg,mg_accurate,mg_pcg2,mg_pcg4_newton4,mg_pcg6_newton,pcg50,pcg200 --steps 10 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 16
    for scene in block cantilever hanging_sphere; do
      timeout 90 python3 -m gfem_app.bench tradeoff --scene $scene --resolution 35k --steps 20 --reference mg_pcg_converged \
        --configs mg,mg_accurate,mg_pcg4_newton4,pcg50,pcg200 --device cuda --out "$OUT/tradeoff_${scene}_35k_gpu.json" \
        --markdown "$OUT/tradeoff_${scene}_35k_gpu.md" 2>&1 | quiet | tail -n 8
    done
    ;;
  f)  # 160k rows, newton's VBD, and the interactive step on cuda (<= 9 min)
    timeout 200 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 160k \
      --configs mg,mg_accurate,mg_pcg2,pcg50,pcg200 --steps 10 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_160k_gpu.json" --markdown "$OUT/onestep_160k_gpu.md" 2>&1 | quiet | tail -n 8
    timeout 150 python3 -m gfem_app.bench tradeoff --scene hanging_sphere --resolution 160k --steps 20 --reference mg_pcg_converged \
      --configs mg,mg_accurate,pcg50,pcg200$VBD --device cuda --out "$OUT/tradeoff_hanging_sphere_160k_gpu.json" \
      --markdown "$OUT/tradeoff_hanging_sphere_160k_gpu.md" 2>&1 | quiet | tail -n 7
    [ -n "$VBD" ] && timeout 100 python3 -m gfem_app.bench tradeoff --scene hanging_sphere --resolution 35k --steps 20 \
      --reference mg_pcg_converged --configs mg_accurate,pcg50$VBD --device cuda --out "$OUT/tradeoff_vbd_hanging_sphere_35k_gpu.json" \
      --markdown "$OUT/tradeoff_vbd_hanging_sphere_35k_gpu.md" 2>&1 | quiet | tail -n 6
    timeout 150 python3 -m gfem_app.bench interactive --scenarios palpate,cut,tear --resolution 35k --device cuda \
      --out "$OUT/interactive_35k_gpu.json" --markdown "$OUT/interactive_35k_gpu.md" --png "$OUT/interactive_35k_gpu.png" 2>&1 | quiet | tail -n 8
    ;;
  g)  # one call for a short budget (<= 8 min): the default on cuda, checked, at 35k and 160k, VBD, the node's step
    GFEM_TEST_DEVICE=cuda timeout 100 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py \
      tests/test_default_solver.py 2>&1 | quiet | tail -n 20 | tee "$OUT/pytest_cuda.txt"
    timeout 110 python3 -m gfem_app.bench onestep --scenes hanging_sphere,block --resolution 35k \
      --configs mg,mg_accurate,pcg50,pcg200 --steps 10 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 12
    timeout 150 python3 -m gfem_app.bench tradeoff --scene hanging_sphere --resolution 160k --steps 20 --reference mg_pcg_converged \
      --configs mg,mg_accurate,pcg50,pcg200$VBD --device cuda --out "$OUT/tradeoff_hanging_sphere_160k_gpu.json" \
      --markdown "$OUT/tradeoff_hanging_sphere_160k_gpu.md" 2>&1 | quiet | tail -n 9
    timeout 100 python3 -m gfem_app.bench interactive --scenarios palpate,tear --resolution 35k --device cuda \
      --out "$OUT/interactive_35k_gpu.json" --markdown "$OUT/interactive_35k_gpu.md" --png "$OUT/interactive_35k_gpu.png" 2>&1 | quiet | tail -n 8
    ;;
  h)  # the last few minutes (<= 5.5 min): the default on cuda, checked, at 35k and 160k against PCG and VBD
    GFEM_TEST_DEVICE=cuda timeout 70 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py 2>&1 \
      | quiet | tail -n 20 | tee "$OUT/pytest_cuda.txt"
    timeout 100 python3 -m gfem_app.bench onestep --scenes hanging_sphere,block --resolution 35k \
      --configs mg,mg_accurate,pcg50 --steps 8 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 10
    timeout 150 python3 -m gfem_app.bench tradeoff --scene hanging_sphere --resolution 160k --steps 12 --reference mg_pcg_converged \
      --configs mg,mg_accurate,pcg50,pcg200$VBD --device cuda --out "$OUT/tradeoff_hanging_sphere_160k_gpu.json" \
      --markdown "$OUT/tradeoff_hanging_sphere_160k_gpu.md" 2>&1 | quiet | tail -n 9
    ;;
  s1)  # most important first: a call cut short by the device budget keeps what ran
    GFEM_TEST_DEVICE=cuda timeout 70 python3 -m pytest -q -p no:cacheprovider tests/test_device_solve.py 2>&1 \
      | quiet | tail -n 25 | tee "$OUT/pytest_cuda.txt"
    timeout 110 python3 -m gfem_app.bench onestep --scenes hanging_sphere,block --resolution 35k \
      --configs mg,mg_accurate,mg_pcg2,mg_pcg4_newton4,pcg50,pcg200 --steps 10 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_35k_gpu.json" --markdown "$OUT/onestep_35k_gpu.md" 2>&1 | quiet | tail -n 16
    timeout 170 python3 -m gfem_app.bench tradeoff --scene hanging_sphere --resolution 160k --steps 20 --reference mg_pcg_converged \
      --configs mg,mg_accurate,pcg50,pcg200$VBD --device cuda --out "$OUT/tradeoff_hanging_sphere_160k_gpu.json" \
      --csv "$OUT/tradeoff_hanging_sphere_160k_gpu.csv" --png "$OUT/tradeoff_hanging_sphere_160k_gpu.png" \
      --markdown "$OUT/tradeoff_hanging_sphere_160k_gpu.md" 2>&1 | quiet | tail -n 9
    timeout 100 python3 -m gfem_app.bench interactive --scenarios palpate,cut,tear --resolution 35k --device cuda \
      --out "$OUT/interactive_35k_gpu.json" --markdown "$OUT/interactive_35k_gpu.md" --png "$OUT/interactive_35k_gpu.png" 2>&1 | quiet | tail -n 8
    timeout 60 python3 -m benchmarks.free_fall --cells 18 --device cuda --out "$OUT/free_fall_35k_gpu.json" 2>&1 | quiet | tail -n 12
    timeout 130 python3 -m gfem_app.bench onestep --scenes hanging_sphere --resolution 160k \
      --configs mg,mg_accurate,pcg50,pcg200 --steps 10 --reference mg_pcg_converged \
      --device cuda --out "$OUT/onestep_160k_gpu.json" --markdown "$OUT/onestep_160k_gpu.md" 2>&1 | quiet | tail -n 8
    ;;
  s2)
    GFEM_TEST_DEVICE=cuda timeout 100 python3 -m pytest -q -p no:cacheprovider tests/test_default_solver.py 2>&1 \
      | quiet | tail -n 10 | tee "$OUT/pytest_cuda_default.txt"
    timeout 100 python3 -m gfem_app.bench interactive --scenarios palpate,cut,tear --resolution 160k --device cuda \
      --out "$OUT/interactive_160k_gpu.json" --markdown "$OUT/interactive_160k_gpu.md" --png "$OUT/interactive_160k_gpu.png" 2>&1 | quiet | tail -n 8
    for scene in block cantilever; do
      timeout 70 python3 -m gfem_app.bench tradeoff --scene $scene --resolution 35k --steps 20 --reference mg_pcg_converged \
        --configs mg,mg_accurate,pcg50,pcg200 --device cuda --out "$OUT/tradeoff_${scene}_35k_gpu.json" \
        --csv "$OUT/tradeoff_${scene}_35k_gpu.csv" --png "$OUT/tradeoff_${scene}_35k_gpu.png" \
        --markdown "$OUT/tradeoff_${scene}_35k_gpu.md" 2>&1 | quiet | tail -n 8
    done
    for res in 35k 160k; do
      timeout 40 python3 -m benchmarks.profile_node_step --device cuda --resolution $res --out "$OUT/node_step_${res}_gpu.json" 2>&1 | quiet | tail -n 3
    done
    timeout 45 python3 -m benchmarks.instrument_cost --resolution 35k --device cuda --steps 40 --rounds 1 --out "$OUT/instrument_cost_35k_gpu.json" 2>&1 | quiet | tail -n 8
    timeout 25 python3 -m benchmarks.dense_cholesky --device cuda --counts 50,200,600 --out "$OUT/dense_cholesky_gpu.json" 2>&1 | quiet | tail -n 6
    GFEM_TEST_DEVICE=cuda timeout 100 python3 -m pytest -q -p no:cacheprovider tests/test_mg_pcg.py 2>&1 | quiet | tail -n 10 | tee "$OUT/pytest_cuda_mg_pcg.txt"
    ;;
  s3)
    [ -n "$VBD" ] && timeout 100 python3 -m gfem_app.bench tradeoff --scene hanging_sphere --resolution 35k --steps 20 \
      --reference mg_pcg_converged --configs mg,mg_accurate,pcg50,pcg200$VBD --device cuda --out "$OUT/tradeoff_hanging_sphere_35k_gpu.json" \
      --csv "$OUT/tradeoff_hanging_sphere_35k_gpu.csv" --png "$OUT/tradeoff_hanging_sphere_35k_gpu.png" \
      --markdown "$OUT/tradeoff_hanging_sphere_35k_gpu.md" 2>&1 | quiet | tail -n 8
    timeout 120 python3 -m pytest -q -p no:cacheprovider tests/test_solver.py tests/test_contact.py -k cuda 2>&1 \
      | quiet | tail -n 15 | tee "$OUT/pytest_cuda_vs_cpu.txt"
    ;;
esac
