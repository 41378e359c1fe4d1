"""What a call costs from Python (BENCHMARKS.md, "Python package").

- `Robot.fk_batch` of 100 000 configurations (best of 20; compare with the criterion bench
  `fk_batch_row_major 100k`, the same Rust function without the Python layer);
- `Executor.step` per call over whole runs of the default plan under breathing offsets, the
  Python loop included (`ex.step(offset_m=seq[ex.point])`, reading `cmd.q`), against the loop
  body's own time in the same run measured by `simulate` (`summary["compute"]`);
- `Robot.fk` and `Robot.ik` one call at a time.

Run: python python/bench/bench_python.py  (with the package installed)
"""

from __future__ import annotations

import statistics
import time

import numpy as np

import flexpath


def best(f, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        out.append(time.perf_counter() - t)
    return min(out)


def main() -> None:
    robot = flexpath.Robot("panda")
    lim = robot.limits
    rng = np.random.default_rng(42)
    Q = lim["q_min_rad"] + rng.random((100_000, 7)) * (lim["q_max_rad"] - lim["q_min_rad"])
    robot.fk_batch(Q)
    fk_batch = best(lambda: robot.fk_batch(Q), 20)
    print(f"fk_batch 100k: {fk_batch * 1e3:.2f} ms ({fk_batch / 1e5 * 1e9:.0f} ns per configuration)")

    q = Q[0]
    n = 20_000
    fk_one = best(lambda: [robot.fk(q) for _ in range(n)], 5) / n
    print(f"fk one call: {fk_one * 1e6:.2f} us")
    T = robot.fk(q)
    ik_one = best(lambda: [robot.ik(T, q7=q[6]) for _ in range(n)], 5) / n
    print(f"ik one call (all branches): {ik_one * 1e6:.2f} us")

    plan = flexpath.plan(robot)
    seq = plan.offsets("sine")
    per_step = []
    for _ in range(5):
        ex = plan.executor()
        steps = 0
        t = time.perf_counter()
        while not ex.done:
            p = ex.point
            cmd = ex.step(offset_m=seq[p] if p < len(seq) else None)
            cmd.q
            steps += 1
        per_step.append((time.perf_counter() - t) / steps)
    run = flexpath.simulate(plan, seq)
    compute = run.summary["compute"]
    print(
        f"executor.step from Python: {min(per_step) * 1e6:.2f} us per call (best of 5 runs, "
        f"median {statistics.median(per_step) * 1e6:.2f} us; {steps} steps a run); "
        f"the loop body in Rust (simulate, same plan and offsets): median {compute['median_us']:.2f} us, "
        f"p99 {compute['p99_us']:.2f} us"
    )


if __name__ == "__main__":
    main()
