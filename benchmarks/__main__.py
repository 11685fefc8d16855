"""``python -m benchmarks [--quick] [--repeats N] [--out DIR]`` (see ``benchmarks/README.md``)."""

from __future__ import annotations

import os
import sys

# before casadi is imported anywhere: single-threaded linear algebra (see slung.cli.bench)
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")


def main(argv=None) -> int:
    """Entry point; typed errors become one line on stderr (exit 3 input, 4 solver)."""
    import argparse

    from slung.cli.bench import _add_arguments, run
    from slung.cli.common import run_tool

    parser = argparse.ArgumentParser(prog="python -m benchmarks",
                                     description="slung benchmarks (flat vs collocation)")
    _add_arguments(parser)
    args = parser.parse_args(argv)
    return run_tool("python -m benchmarks", lambda: run(args))

if __name__ == "__main__":
    sys.exit(main())
