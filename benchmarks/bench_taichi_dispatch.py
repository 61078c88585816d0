"""What a Taichi CPU loop costs to start: parallel (thread pool) against serialized loops.

Usage: python benchmarks/bench_taichi_dispatch.py [--loops 8] [--size 1000] [--launches 2000]
       [--threads 0]
Each kernel runs ``--loops`` light loops over ``--size`` elements, either handed to Taichi's
thread pool (plain top-level loops) or serialized on the launching thread.  The difference per
loop is the dispatch cost that decided the fluid's CPU design (``PBFFluid(pair_loops="half")``:
one serial launch per step instead of ~10 parallel loops per substep).  Both kernels are timed
alternately in one process; the ratio is what to compare across machines.
"""

from __future__ import annotations

import argparse
import statistics
import time

import taichi as ti


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--loops", type=int, default=8, help="loops per kernel")
    ap.add_argument("--size", type=int, default=1000, help="elements per loop")
    ap.add_argument("--launches", type=int, default=2000, help="launches per timing")
    ap.add_argument("--repeats", type=int, default=3, help="timings per kernel (median kept)")
    ap.add_argument("--threads", type=int, default=0, help="CPU threads (0 = Taichi default)")
    args = ap.parse_args()
    if args.loops < 1 or args.size < 1 or args.launches < 1 or args.repeats < 1:
        raise ValueError("--loops, --size, --launches and --repeats must be >= 1")
    init = {"cpu_max_num_threads": args.threads} if args.threads > 0 else {}
    ti.init(arch=ti.cpu, log_level=ti.WARN, offline_cache=False, **init)
    data = ti.field(ti.f32, args.size)

    @ti.kernel
    def parallel_loops():
        for _ in ti.static(range(args.loops)):
            for i in range(args.size):
                data[i] += 1.0

    @ti.kernel
    def serial_loops():
        for _ in ti.static(range(args.loops)):
            ti.loop_config(serialize=True)
            for i in range(args.size):
                data[i] += 1.0

    kernels = {"parallel": parallel_loops, "serialized": serial_loops}
    times: dict[str, list[float]] = {name: [] for name in kernels}
    for k in kernels.values():  # compile
        k()
    ti.sync()
    for _ in range(args.repeats):
        for name, k in kernels.items():
            t0 = time.perf_counter()
            for _ in range(args.launches):
                k()
            ti.sync()
            times[name].append((time.perf_counter() - t0) / args.launches)
    par, ser = (statistics.median(times[n]) for n in ("parallel", "serialized"))
    print(f"{'loops':>12} {'per launch (us)':>16} {'per loop (us)':>14}")
    for name, t in (("parallel", par), ("serialized", ser)):
        print(f"{name:>12} {t * 1e6:>16.1f} {t * 1e6 / args.loops:>14.2f}")
    print(f"ratio parallel / serialized: {par / ser:.1f}x; dispatch per parallel loop "
          f"~{(par - ser) * 1e6 / args.loops:.1f} us")


if __name__ == "__main__":
    main()
