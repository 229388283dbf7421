"""Compile every Warp kernel ahead, so that a user's first fit or render does not wait for it.

    python -m app.compile_kernels        # setup.sh runs it; safe to run again (then it only loads)

Warp compiles a module the first time one of its kernels is launched and keeps the binary in its
kernel cache (`$WARP_CACHE_PATH`, else Warp's default folder), keyed by the module's source. On a
fresh machine the fit's first step otherwise spends about 40 s compiling. The kernels of the
precompute and the lookups (float32, and the float64 twin the gradient checks and the reference
refreshes use) and the image renderer's are loaded here with one thread per core (Warp compiles
the modules in parallel).
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def compile_all_kernels(max_workers: int | None = None) -> float:
    """Load (compiling where the cache lacks them) every module with Warp code; returns the seconds it took."""
    import warp as wp

    from atmos_warp import kernel_variants

    for precision in kernel_variants.PRECISIONS:
        kernel_variants.load(precision)
    import render.image_kernels  # noqa: F401  (its module holds the renderer's kernels)

    before = time.perf_counter()
    wp.force_load(device="cpu", max_workers=max_workers or os.cpu_count())  # every imported module with Warp code
    return time.perf_counter() - before


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.compile_kernels", description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, help="compile threads (default: one per core)")
    args = parser.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        print(f"compile_kernels: error: --workers {args.workers}: must be at least 1", file=sys.stderr)
        return 2
    seconds = compile_all_kernels(args.workers)
    print(f"compile_kernels: every Warp kernel compiled or loaded from the cache in {seconds:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
