"""Throughput of a sweep on local Dask workers against the same runs in one process, and the cost per task.

Usage::

    python benchmarks/bench_sweep.py                 # 8 short simulations, 2 workers
    python benchmarks/bench_sweep.py --runs 16 --strain 40 --n 64
    python benchmarks/bench_sweep.py --task cpu      # a CPU-bound stand-in instead of the simulator

Prints, for the same tasks (same seeds, so the same work):

- the wall time in one process (``run_tasks(..., workers=0)``, no Dask),
- the wall time on a local cluster of ``--workers`` processes (started beforehand,
  its start-up time printed separately), and the speed-up with and without it,
- the overhead per task of the execution layer: no-op tasks through the cluster
  (scheduling, pickling, the atomic result folder) and in one process (the files alone).

Both sides warm up first (imports, numba's cache), so the figures are the
steady state a long sweep sees. On a 2-core machine shared with other jobs
the speed-up is noisy; run it when the machine is otherwise idle.
"""

from __future__ import annotations

import os

# One BLAS/OpenMP thread in this process too, as Dask's nanny sets for its workers
# (distributed.nanny.pre-spawn-environ): the baseline and the workers do the same work
# the same way. Must happen before numpy is imported.
for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipelines.execution import Task, run_tasks  # noqa: E402
from pipelines.sweep import SweepConfig, simulate_point, sweep_tasks  # noqa: E402


def cpu_task(ctx):
    """A deterministic CPU-bound stand-in (pure Python, ~0.5 s): what the simulator's step loop costs."""
    x = float(ctx.params["x"])
    for _ in range(int(ctx.params["iterations"])):
        x = (x * 1.000001 + 0.5) % 1000.0
    return {"x": x}


def noop_task(ctx):
    return {"i": ctx.params["i"]}


def _simulator_available() -> bool:
    try:
        from simulation import SimulationParams, simulate  # noqa: F401

        from actintrack.turns import classify_turns  # noqa: F401
    except ImportError:
        return False
    return True


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=8, help="tasks in the timed sweep")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--task", choices=["auto", "simulation", "cpu"], default="auto")
    parser.add_argument("--strain", type=float, default=20.0, help="strain of each simulation")
    parser.add_argument("--n", type=int, default=32, help="points on the filament")
    parser.add_argument("--mu-bar-over-c", type=float, default=1000.0)
    parser.add_argument("--lp-over-l", type=float, default=2.0)
    parser.add_argument("--noop-tasks", type=int, default=200, help="tasks for the overhead measurement")
    args = parser.parse_args(argv)

    kind = args.task
    if kind == "auto":
        kind = "simulation" if _simulator_available() else "cpu"
    if kind == "simulation":
        config = SweepConfig(mubar_over_c=(args.mu_bar_over_c,), lp_over_l=(args.lp_over_l,),
                             seeds=args.runs + args.workers, strain=args.strain, n_points=args.n)
        all_tasks = sweep_tasks(config)
        func = simulate_point
        label = (f"simulations (mubar/c = {args.mu_bar_over_c:g}, lp/L = {args.lp_over_l:g}, "
                 f"N = {args.n}, {args.strain:g} strain, nonlocal)")
    else:
        all_tasks = [Task(f"cpu{i:03d}", {"x": i, "iterations": 3_000_000}) for i in range(args.runs + args.workers)]
        func = cpu_task
        label = "CPU-bound stand-in tasks (pure Python loop)"
    warmup, tasks = all_tasks[:args.workers], all_tasks[args.workers:]

    from distributed import Client, LocalCluster

    root = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    try:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"tasks: {len(tasks)} {label}")
        print(f"machine: {cores} cores, load average {load:.2f} at start"
              + ("  (WARNING: busy machine, the speed-up is not meaningful)" if load > 0.5 * cores else ""))
        # ---- one process
        run_tasks(warmup[:1], func, root / "warm_serial", workers=0, progress=False)
        t0 = time.perf_counter()
        serial = run_tasks(tasks, func, root / "serial", workers=0, progress=False)
        t_serial = time.perf_counter() - t0
        assert serial.ok, serial.to_dict()
        per_task = [o.elapsed_s for o in serial.outcomes]

        # ---- local cluster
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
        client.wait_for_workers(args.workers)
        t_start = time.perf_counter() - t0
        try:
            address = cluster.scheduler_address
            run_tasks(warmup, func, root / "warm_dask", scheduler=address, progress=False)
            t0 = time.perf_counter()
            parallel = run_tasks(tasks, func, root / "dask", scheduler=address, progress=False)
            t_parallel = time.perf_counter() - t0
            assert parallel.ok, parallel.to_dict()

            noops = [Task(f"noop{i:04d}", {"i": i}) for i in range(args.noop_tasks)]
            t0 = time.perf_counter()
            run_tasks(noops, noop_task, root / "noop_dask", scheduler=address, progress=False)
            t_noop_dask = time.perf_counter() - t0
        finally:
            client.close()
            cluster.close()
        t0 = time.perf_counter()
        run_tasks(noops, noop_task, root / "noop_serial", workers=0, progress=False)
        t_noop_serial = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_tasks(noops, noop_task, root / "noop_serial_nosync", workers=0, progress=False, durable=False)
        t_noop_nosync = time.perf_counter() - t0

        # same seeds, same work: the results must agree
        from pipelines.execution import read_result

        same = all(read_result(root / "serial", t.name)["result"] == read_result(root / "dask", t.name)["result"]
                   for t in tasks if kind == "cpu")
        print(f"one task in one process: median {sorted(per_task)[len(per_task) // 2]:.3f} s "
              f"(min {min(per_task):.3f}, max {max(per_task):.3f})")
        print(f"one process:             {t_serial:8.2f} s   {len(tasks) / t_serial:6.3f} tasks/s")
        print(f"{args.workers} local workers:         {t_parallel:8.2f} s   {len(tasks) / t_parallel:6.3f} tasks/s"
              f"   (cluster start-up {t_start:.2f} s, not included)")
        print(f"speed-up:                {t_serial / t_parallel:8.2f} x   "
              f"(with start-up: {t_serial / (t_parallel + t_start):.2f} x; ideal {args.workers})")
        print(f"overhead per task:       {1e3 * t_noop_dask / len(noops):8.2f} ms on the cluster "
              f"({len(noops)} no-op tasks, {args.workers} workers), "
              f"{1e3 * t_noop_serial / len(noops):.2f} ms in one process "
              f"({1e3 * t_noop_nosync / len(noops):.2f} ms of it without fsync, durable=False)")
        if kind == "cpu":
            print(f"results identical in both runs: {same}")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
