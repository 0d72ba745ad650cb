"""The execution layer (pipelines.execution) with stand-in tasks.

What is checked: a finished task's folder appears complete or not at all;
a re-run skips finished tasks (same key) and redoes changed ones; a failing
task is retried and then recorded without stopping the others; seeds depend
on the task, not on the order or the worker; a run killed with SIGKILL
resumes without recomputing what was finished. One local Dask cluster is
shared by the module (its start costs a few seconds on 2 cores); the kill
test starts one more in its subprocess.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from _killing import result_folders, sigkill_after_results

from actintrack.commands._options import as_flags
from actintrack.errors import ActintrackError
from pipelines import execution
from pipelines.execution import (
    ERRORS_DIR,
    RESULT_FILE,
    STAGING_DIR,
    Task,
    iter_results,
    read_error,
    read_result,
    run_tasks,
    task_key,
    task_seed,
    task_seed_sequence,
)

REPO = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- stand-in tasks

def _log_execution(ctx):
    # one file per execution (unique name), so concurrent workers never share a file
    log_dir = Path(ctx.params["log_dir"])
    log_dir.mkdir(parents=True, exist_ok=True)
    (log_dir / f"{ctx.task.name}.{uuid.uuid4().hex}").write_text(str(ctx.attempt))


def _executions(log_dir: Path, name: str) -> int:
    return len(list(Path(log_dir).glob(f"{name}.*")))


def square_task(ctx):
    """Writes a data file, returns x^2 and a few random draws from its seed."""
    _log_execution(ctx)
    x = ctx.params["x"]
    (ctx.workdir / "data.txt").write_text(f"{x}\n")
    if ctx.params.get("fail_times", 0) >= ctx.attempt:
        raise RuntimeError(f"transient failure on attempt {ctx.attempt}")
    if ctx.params.get("always_fail"):
        raise ValueError("this task always fails")
    if ctx.params.get("bad_input"):
        raise ActintrackError("input.tif: not a TIFF file")
    return {"x2": x * x, "seed": ctx.seed, "draws": ctx.rng().random(3).tolist(), "attempt": ctx.attempt}


def succeed_task(ctx):
    """The same tasks with the cause of failure fixed."""
    _log_execution(ctx)
    return {"x2": ctx.params["x"] ** 2}


def crash_midway_task(ctx):
    """Writes part of its output, then dies without returning (as a killed process would)."""
    (ctx.workdir / "part1.txt").write_text("half")
    if ctx.params.get("crash"):
        raise KeyboardInterrupt  # a BaseException: nothing in the layer catches it
    (ctx.workdir / "part2.txt").write_text("other half")
    return {"ok": True}


def _tasks(log_dir, n=4, **extra):
    return [Task(name=f"t{i}", params={"x": i, "log_dir": str(log_dir), **extra.get(f"t{i}", {})})
            for i in range(n)]


@pytest.fixture(scope="module")
def scheduler_address():
    """One local Dask cluster (2 single-threaded worker processes) for the whole module."""
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


# --------------------------------------------------------------------------- keys and seeds

def test_task_key_is_stable_and_sensitive():
    a = {"mubar": 1000.0, "lp_over_l": 2.0, "seed": 3}
    assert task_key(a) == task_key(dict(reversed(list(a.items()))))  # order of keys is irrelevant
    assert task_key(a) != task_key({**a, "seed": 4})
    assert task_key(a) != task_key({**a, "mubar": 1000.0000000001})  # repr round-trips every float
    assert len(task_key(a)) == 16 and int(task_key(a), 16) >= 0


def test_seed_children_match_numpy_spawn_and_depend_only_on_identity():
    base = 12345
    children = np.random.SeedSequence(base).spawn(5)
    for i, child in enumerate(children):
        # an integer key is exactly the i-th spawned child
        assert np.array_equal(task_seed_sequence(base, i).generate_state(4), child.generate_state(4))
    # string keys: deterministic, distinct between tasks and between base seeds
    assert task_seed(base, "mbc=100|r=0") == task_seed(base, "mbc=100|r=0")
    seeds = {task_seed(base, f"t{i}") for i in range(200)} | {task_seed(base + 1, "t0")}
    assert len(seeds) == 201
    assert all(0 <= s < 2**63 for s in seeds)
    with pytest.raises(ActintrackError):
        task_seed(-1, "t0")


def test_seeds_do_not_depend_on_order_or_worker(tmp_path, scheduler_address):
    tasks = _tasks(tmp_path / "log", n=6)
    serial = run_tasks(tasks, square_task, tmp_path / "serial", workers=0, progress=False, base_seed=7)
    parallel = run_tasks(list(reversed(tasks)), square_task, tmp_path / "dask",
                         scheduler=scheduler_address, progress=False, base_seed=7)
    assert serial.ok and parallel.ok
    for task in tasks:
        a = read_result(tmp_path / "serial", task.name)["result"]
        b = read_result(tmp_path / "dask", task.name)["result"]
        assert a["draws"] == b["draws"] and a["seed"] == b["seed"]
        # and they are the documented child of the base seed
        expected = np.random.default_rng(task_seed_sequence(7, task.name)).random(3).tolist()
        assert a["draws"] == expected
    draws = [read_result(tmp_path / "serial", t.name)["result"]["draws"][0] for t in tasks]
    assert len(set(draws)) == len(tasks)
    # the report keeps the order of the tasks given, whatever the order of completion
    assert [o.name for o in parallel.outcomes] == [t.name for t in reversed(tasks)]


# --------------------------------------------------------------------------- atomic results and resume

def test_result_folder_is_complete_and_records_inputs(tmp_path):
    tasks = _tasks(tmp_path / "log", n=3)
    report = run_tasks(tasks, square_task, tmp_path / "out", workers=0, progress=False)
    assert report.ok and report.n_done == 3 and report.executor == "this process"
    for task in tasks:
        folder = tmp_path / "out" / "tasks" / task.name
        record = json.loads((folder / RESULT_FILE).read_text())
        assert record["status"] == "ok" and record["key"] == task.key and record["name"] == task.name
        assert record["params"]["x"] == task.params["x"]
        assert record["result"]["x2"] == task.params["x"] ** 2
        assert record["files"] == ["data.txt"]
        assert (folder / "data.txt").read_text() == f"{task.params['x']}\n"
        assert sorted(p.name for p in folder.iterdir()) == ["data.txt", RESULT_FILE]  # no temp or token files
    assert not any((tmp_path / "out" / STAGING_DIR).glob("*"))
    assert [name for name, _ in iter_results(tmp_path / "out")] == ["t0", "t1", "t2"]


def test_interrupted_task_leaves_no_result_and_runs_again(tmp_path):
    tasks = [Task("a", {"crash": False}), Task("b", {"crash": True})]
    with pytest.raises(KeyboardInterrupt):
        run_tasks(tasks, crash_midway_task, tmp_path, workers=0, progress=False)
    assert read_result(tmp_path, "a") is not None
    # b died after writing half of its files: nothing of it is published
    assert not (tmp_path / "tasks" / "b").exists()
    assert any((tmp_path / STAGING_DIR).iterdir())  # the half-written staging folder is all that is left
    fixed = [Task("a", {"crash": False}), Task("b", {"crash": False}, key=tasks[1].key)]
    report = run_tasks(fixed, crash_midway_task, tmp_path, workers=0, progress=False)
    assert [o.status for o in report.outcomes] == ["skipped", "done"]
    assert sorted(p.name for p in (tmp_path / "tasks" / "b").iterdir()) == ["part1.txt", "part2.txt", RESULT_FILE]
    assert not any((tmp_path / STAGING_DIR).iterdir())  # leftovers of the interrupted run are cleaned


def test_rerun_skips_finished_and_redoes_changed(tmp_path):
    log = tmp_path / "log"
    tasks = _tasks(log, n=4)
    first = run_tasks(tasks, square_task, tmp_path / "out", workers=0, progress=False)
    assert first.n_done == 4
    again = run_tasks(tasks, square_task, tmp_path / "out", workers=0, progress=False)
    assert again.n_skipped == 4 and again.n_done == 0
    assert again.outcomes[2].result["x2"] == 4  # a skipped task still reports its stored result
    assert all(_executions(log, t.name) == 1 for t in tasks)
    # t1 with a changed parameter: a new key, so it is recomputed and its folder replaced
    changed = list(tasks)
    changed[1] = Task("t1", {"x": 10, "log_dir": str(log)})
    third = run_tasks(changed, square_task, tmp_path / "out", workers=0, progress=False)
    assert [o.status for o in third.outcomes] == ["skipped", "done", "skipped", "skipped"]
    assert read_result(tmp_path / "out", "t1")["result"]["x2"] == 100
    assert (tmp_path / "out" / "tasks" / "t1" / "data.txt").read_text() == "10\n"
    assert _executions(log, "t1") == 2 and _executions(log, "t0") == 1


def test_retry_then_record_failure_without_stopping(tmp_path, scheduler_address):
    log = tmp_path / "log"
    tasks = _tasks(log, n=5, t1={"fail_times": 1}, t2={"always_fail": True}, t3={"bad_input": True})
    report = run_tasks(tasks, square_task, tmp_path / "out", scheduler=scheduler_address,
                       retries=1, progress=False)
    status = {o.name: o for o in report.outcomes}
    assert [status[n].status for n in ("t0", "t1", "t2", "t3", "t4")] == ["done", "done", "failed", "failed", "done"]
    assert status["t1"].attempts == 2  # failed once, succeeded on the retry
    assert read_result(tmp_path / "out", "t1")["earlier_errors"][0]["error"].startswith("RuntimeError")
    assert status["t2"].attempts == 2 and _executions(log, "t2") == 2  # retried once, then given up
    assert status["t3"].attempts == 1 and _executions(log, "t3") == 1  # bad input: not retried
    error = read_error(tmp_path / "out", "t2")
    assert error["key"] == tasks[2].key and error["attempts"] == 2
    assert error["error"] == "ValueError: this task always fails" and "Traceback" in error["attempt_errors"][-1]["traceback"]
    assert "not a TIFF file" in read_error(tmp_path / "out", "t3")["error"]
    assert not (tmp_path / "out" / "tasks" / "t2").exists()  # a failure is never a result
    assert read_error(tmp_path / "out", "t0") is None
    # next run: the finished are skipped, the failed are tried again and their error records go away
    rerun = run_tasks(tasks, succeed_task, tmp_path / "out", workers=0, progress=False)
    assert [o.status for o in rerun.outcomes] == ["skipped", "skipped", "done", "done", "skipped"]
    assert not any((tmp_path / "out" / ERRORS_DIR).iterdir())


def test_bad_requests_are_one_line_errors(tmp_path):
    with pytest.raises(ActintrackError, match="appears twice"):
        run_tasks([Task("a"), Task("a")], succeed_task, tmp_path, workers=0)
    with pytest.raises(ActintrackError, match="task name"):
        Task("../escape")
    with pytest.raises(ActintrackError, match="not both"):
        run_tasks([Task("a", {"x": 1})], succeed_task, tmp_path, scheduler="tcp://127.0.0.1:1", cluster="slurm")
    with pytest.raises(ActintrackError, match="expected an address"):
        run_tasks([Task("a", {"x": 1})], succeed_task, tmp_path, scheduler="localhost:8786")
    with pytest.raises(ActintrackError, match="workers") as excinfo:
        run_tasks([Task("a", {"x": 1})], succeed_task, tmp_path, workers=-1)
    # the library names its parameter; the command line shows the flag
    assert "--workers" in as_flags(str(excinfo.value), excinfo.value.parameter)
    with pytest.raises(ActintrackError, match="choose one of"):
        run_tasks([Task("a", {"x": 1})], succeed_task, tmp_path, cluster="condor")


def test_second_run_into_the_same_folder_is_refused(tmp_path):
    with execution._exclusive(tmp_path):
        with pytest.raises(ActintrackError, match="another run"):
            run_tasks([Task("a", {"x": 1})], succeed_task, tmp_path, workers=0, progress=False)
    # the lock goes with its holder
    assert run_tasks([Task("a", {"x": 1, "log_dir": str(tmp_path / "log")})], succeed_task, tmp_path,
                     workers=0, progress=False).ok


# --------------------------------------------------------------------------- batch clusters

def test_cluster_config_file_is_parsed(tmp_path):
    path = tmp_path / "slurm.toml"
    path.write_text(textwrap.dedent("""
        [slurm]
        queue = "short"
        account = "mylab"
        cores = 4
        processes = 4
        memory = "16GB"
        walltime = "01:00:00"
        job-extra-directives = ["--qos=normal"]
        jobs = 5
    """))
    kwargs, scaling = execution.load_cluster_config(path, "slurm")
    assert kwargs == {"queue": "short", "account": "mylab", "cores": 4, "processes": 4, "memory": "16GB",
                      "walltime": "01:00:00", "job_extra_directives": ["--qos=normal"]}
    assert scaling == {"jobs": 5}
    (tmp_path / "bad.toml").write_text("jobs = -2\n")
    with pytest.raises(ActintrackError, match="jobs must be"):
        execution.load_cluster_config(tmp_path / "bad.toml", "slurm")
    with pytest.raises(ActintrackError, match="not found"):
        execution.load_cluster_config(tmp_path / "missing.toml", "slurm")


def test_cluster_without_dask_jobqueue_says_how_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask_jobqueue", None)  # makes `import dask_jobqueue` fail here
    with pytest.raises(ActintrackError, match=r"pip install 'actintrack\[cluster\]'"):
        run_tasks([Task("a", {"x": 1})], succeed_task, tmp_path, cluster="slurm", progress=False)


def test_slurm_job_script_follows_the_config_file(tmp_path):
    pytest.importorskip("dask_jobqueue", reason="dask-jobqueue (the 'cluster' extra) is not installed")
    path = tmp_path / "slurm.toml"
    path.write_text('queue = "short"\naccount = "mylab"\ncores = 2\nprocesses = 2\nmemory = "4GB"\n'
                    'walltime = "00:30:00"\njobs = 0\nscheduler_options = {dashboard_address = ":0"}\n')
    cluster = execution._jobqueue_cluster("slurm", path, workers=None)  # jobs = 0: nothing is submitted
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "#SBATCH -p short" in script and "#SBATCH -A mylab" in script
    assert "#SBATCH -t 00:30:00" in script and "--nworkers 2" in script and "--nthreads 1" in script


# --------------------------------------------------------------------------- SIGKILL and resume

def slow_task(ctx):
    """Logs its execution, writes one file, sleeps, writes another: a kill can land in between."""
    _log_execution(ctx)
    (ctx.workdir / "first.txt").write_text("1")
    time.sleep(ctx.params["seconds"])
    (ctx.workdir / "second.txt").write_text("2")
    return {"x": ctx.params["x"]}


def _slow_tasks(log, n):
    return [Task(f"slow{i:02d}", {"x": i, "seconds": 0.6, "log_dir": str(log)}) for i in range(n)]


# The child imports this module (tests/ is on its PYTHONPATH) and runs a sweep of slow tasks
# on its own local cluster, exactly as `actintrack sweep` would.
_CHILD = textwrap.dedent('''
    import sys
    from pipelines.execution import run_tasks
    from test_execution import _slow_tasks, slow_task

    if __name__ == "__main__":
        out, log, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
        run_tasks(_slow_tasks(log, n), slow_task, out, workers=2, progress=False)
''')


def test_sigkill_midway_then_resume_without_recomputing(tmp_path, scheduler_address):
    pytest.importorskip("psutil")
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    out, log, n = tmp_path / "out", tmp_path / "log", 12
    env = {**os.environ,
           "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests"), os.environ.get("PYTHONPATH", "")])}
    child = subprocess.Popen([sys.executable, str(script), str(out), str(log), str(n)], cwd=REPO, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    sigkill_after_results(child, out, 3, timeout_s=90)
    finished = result_folders(out)
    assert 3 <= len(finished) < n, "the kill should land midway"
    for name in finished:  # every published folder is complete
        folder = out / "tasks" / name
        assert sorted(p.name for p in folder.iterdir()) == ["first.txt", RESULT_FILE, "second.txt"]
        assert json.loads((folder / RESULT_FILE).read_text())["status"] == "ok"
    mtimes = {name: (out / "tasks" / name / RESULT_FILE).stat().st_mtime_ns for name in finished}

    tasks = _slow_tasks(log, n)
    report = run_tasks(tasks, slow_task, out, scheduler=scheduler_address, progress=False)
    assert report.ok and {o.name for o in report.outcomes if o.status == "skipped"} == finished
    assert report.n_done == n - len(finished)
    assert result_folders(out) == {t.name for t in tasks}
    for name in finished:  # finished before the kill: executed once, never touched again
        assert _executions(log, name) == 1
        assert (out / "tasks" / name / RESULT_FILE).stat().st_mtime_ns == mtimes[name]
    assert not any((out / STAGING_DIR).iterdir())
