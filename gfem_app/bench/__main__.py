"""`python -m gfem_app.bench step ...`: the benches without the rest of the `gfem` command, so they
run where ROS 2 is not installed (the GPU machine): the same arguments as `gfem bench ...`."""

import argparse
import sys

from gfem_app import bench
from gfem_sim import logs
from gfem_sim.errors import GfemError


def main(argv=None) -> int:
    logs.configure()
    parser = argparse.ArgumentParser(prog="python -m gfem_app.bench")
    bench.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    try:
        return bench.main(args)
    except GfemError as exc:
        print(f"gfem bench: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
