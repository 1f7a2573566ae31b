"""Compile Warp modules for sm_90 (H100/H200) ahead of time into the kernel cache.

Runs on a machine without a GPU (Warp ships NVRTC); the GPU job then loads the cached cubins
instead of compiling them on the leased device, whose time is short.

    python -m benchmarks.precompile_cuda            # gfem's own modules
    python -m benchmarks.precompile_cuda --all      # every module the GPU jobs load, newton's (the VBD peer) too

--all first runs a one-step speed/accuracy sweep of the block scene on `cpu` (every solver
family, the tool, the Newton VBD peer), so that every generic kernel the GPU job launches has
its overloads; then it compiles every Warp module that sweep loaded (newton declares many more it does not use).
"""

import argparse
import sys
import time

import warp as wp

from gfem_app.bench.tradeoff import bench_tradeoff
from gfem_sim.kernels import MODULES as GFEM_MODULES


def _loaded_modules() -> list:
    from warp._src.context import user_modules

    return [m for m in user_modules.values() if m.execs]  # loaded (on cpu) by the sweep, not only declared


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--all", action="store_true", help="every module a CPU sweep loads (newton's and Warp's own too)")
    parser.add_argument("--arch", type=int, default=90)
    args = parser.parse_args()
    modules = list(GFEM_MODULES)
    if args.all:
        print("[precompile] a one-step sweep on cpu, to instantiate every kernel the GPU job uses", file=sys.stderr)
        bench_tradeoff("block", resolution="5k", steps=1, device="cpu", log=lambda *a: None)
        modules = _loaded_modules()
    for k, module in enumerate(modules, 1):
        name = getattr(module, "name", None) or module.__name__
        t = time.perf_counter()
        try:
            paths = wp.compile_aot_module(module, arch=args.arch)
        except Exception as exc:  # noqa: BLE001 - one failing module should not stop the others
            print(f"[precompile] {k}/{len(modules)} {name}: FAILED ({type(exc).__name__}: {exc})", file=sys.stderr)
            continue
        print(f"[precompile] {k}/{len(modules)} {name}: {time.perf_counter() - t:.1f} s -> {[p.name for p in paths]}",
              file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
