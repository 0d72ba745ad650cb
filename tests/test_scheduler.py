"""Sweeps and campaigns on real schedulers: a separate `dask scheduler` / `dask worker`, and SLURM.

1. `dask scheduler` and `dask worker` are started as their own processes
   (loopback only, on free ports), and `actintrack sweep` and `actintrack
   batch` run through `--scheduler`: every result must come from one of the
   worker processes (the pid in result.json), and a rerun must skip them all.
2. A one-node SLURM cluster from Debian's packages (slurm-wlm, munge): munged,
   slurmctld and slurmd are started as root by the fixture with a private
   configuration (own ports, state and socket; proctrack/linuxproc, task/none,
   no cgroups, no accounting), and `actintrack sweep --cluster slurm` submits
   its Dask workers as SLURM jobs (dask-jobqueue). Checked: the runs finish on
   the jobs' workers and the jobs are gone afterwards; a job cancelled with
   scancel while it works costs nothing (its task runs again on the other job);
   a sweep whose every job was cancelled (and whose driver was killed) resumes
   on a rerun without recomputing what had finished. Skipped where the daemons
   cannot be started (not root, packages absent).

All are `slow` tests (about 35 s for the Dask part, 110 s for SLURM, on 2 cores).

Every process started here is stopped by its fixture's finalizer.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from _killing import result_folders

from pipelines.execution import RESULT_FILE, STAGING_DIR

psutil = pytest.importorskip("psutil")

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_data"
# A tiny sweep: two points at lp/L = 2, N = 16, a few strain units (about a second a run once compiled).
TINY_SWEEP = ["--mu-bar-over-c", "100,1000", "--lp-over-l", "2", "--seeds", "1", "--strain", "4", "--n", "16"]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra) -> dict:
    path = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path, **extra}


def _stop(processes, timeout: float = 15) -> None:
    """SIGTERM each process (and its children), then SIGKILL what is left."""
    procs = []
    for popen in processes:
        with contextlib.suppress(psutil.NoSuchProcess):
            parent = psutil.Process(popen.pid)
            procs.extend([parent, *parent.children(recursive=True)])
    for proc in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            proc.terminate()
    _, alive = psutil.wait_procs(procs, timeout=timeout)
    for proc in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            proc.kill()
    psutil.wait_procs(alive, timeout=5)
    for popen in processes:
        with contextlib.suppress(Exception):
            popen.wait(timeout=5)


def _actintrack(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "actintrack", *map(str, args)], cwd=REPO, env=env or _env(),
                          capture_output=True, text=True, timeout=timeout)


def _result_pids(out: Path, results_dir: str) -> set[int]:
    return {json.loads(p.read_text())["pid"] for p in (out / results_dir).glob(f"*/{RESULT_FILE}")}


# --------------------------------------------------------------------------- dask scheduler + workers

@pytest.fixture(scope="module")
def dask_processes(tmp_path_factory):
    """`dask scheduler` and `dask worker` (2 processes of 1 thread) on loopback; yields (address, worker)."""
    from distributed import Client

    folder = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = [open(folder / "scheduler.log", "w"), open(folder / "worker.log", "w")]  # noqa: SIM115
    scheduler = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                                  str(port), "--no-dashboard"], cwd=REPO, env=_env(), stdout=logs[0],
                                 stderr=subprocess.STDOUT)
    worker = subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", "2", "--nthreads", "1",
                               "--host", "127.0.0.1", "--no-dashboard", "--local-directory", str(folder / "work")],
                              cwd=REPO, env=_env(), stdout=logs[1], stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90
        client = None
        while client is None:
            try:
                client = Client(address, timeout=5)
            except OSError:
                assert time.monotonic() < deadline, (folder / "scheduler.log").read_text()[-2000:]
                assert scheduler.poll() is None, (folder / "scheduler.log").read_text()[-2000:]
                time.sleep(0.5)
        with client:
            client.wait_for_workers(2, timeout=90)
        yield address, worker
    finally:
        _stop([worker, scheduler])
        for log in logs:
            log.close()


@pytest.mark.slow
def test_sweep_runs_on_separate_dask_workers_and_resumes(dask_processes, tmp_path):
    address, worker = dask_processes
    out = tmp_path / "sweep"
    done = _actintrack("sweep", *TINY_SWEEP, "--scheduler", address, "--out", out, "--quiet", "--json",
                       "--no-figures")
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout)
    assert summary["n_done"] == 2 and summary["n_failed"] == 0
    assert address in summary["executor"]
    worker_pids = {p.pid for p in psutil.Process(worker.pid).children(recursive=True)}
    assert _result_pids(out, "tasks") <= worker_pids  # computed by the `dask worker` processes
    again = _actintrack("sweep", *TINY_SWEEP, "--scheduler", address, "--out", out, "--quiet", "--json",
                        "--no-figures")
    assert again.returncode == 0 and json.loads(again.stdout)["n_skipped"] == 2


@pytest.mark.slow
def test_batch_runs_on_separate_dask_workers(dask_processes, tmp_path):
    address, worker = dask_processes
    out = tmp_path / "batch"
    done = _actintrack("batch", SAMPLES / "tumbling_rod.tif", SAMPLES / "u_turn.tif", "--frames", "0:6",
                       "--no-overlay", "--no-report", "--scheduler", address, "--out", out, "--quiet", "--json")
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout)
    assert summary["n_done"] == 2 and {m["run_status"] for m in summary["movies"]} == {"ok"}
    worker_pids = {p.pid for p in psutil.Process(worker.pid).children(recursive=True)}
    assert _result_pids(out, "movies") <= worker_pids
    for stem in ("tumbling_rod", "u_turn"):
        frames = (out / "movies" / stem / f"{stem}_frames.csv").read_text().splitlines()
        assert len(frames) == 1 + 6  # header and the six frames asked for


# --------------------------------------------------------------------------- SLURM

_SLURM_CONF = """\
ClusterName=actintrack-test
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={d_port}
AuthType=auth/munge
AuthInfo=socket={dir}/munge/munge.sock
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation={dir}/state
SlurmdSpoolDir={dir}/spool
SlurmctldPidFile={dir}/slurmctld.pid
SlurmdPidFile={dir}/slurmd.pid
SlurmctldLogFile={dir}/log/slurmctld.log
SlurmdLogFile={dir}/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
SchedulerType=sched/builtin
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
InactiveLimit=0
KillWait=5
NodeName={host} NodeAddr=127.0.0.1 CPUs=2 RealMemory=4000 State=UNKNOWN
PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP OverSubscribe=YES
"""


class _Slurm:
    """A private one-node SLURM cluster: its folder, the environment to reach it, its daemons."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.env = _env(SLURM_CONF=str(folder / "slurm.conf"))
        self.daemons: list[subprocess.Popen] = []

    def run(self, *command, check=True) -> str:
        done = subprocess.run(command, env=self.env, capture_output=True, text=True, timeout=30)
        if check and done.returncode:
            raise RuntimeError(f"{' '.join(command)}: {done.stderr.strip()}")
        return done.stdout

    def jobs(self) -> list[str]:
        return self.run("squeue", "-h", "-o", "%i").split()

    def wait_no_jobs(self, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while self.jobs():
            assert time.monotonic() < deadline, f"jobs left: {self.jobs()}"
            time.sleep(0.5)

    def config(self, jobs: int) -> Path:
        path = self.folder / f"slurm_{jobs}.toml"
        path.write_text(textwrap.dedent(f"""
            [slurm]
            queue = "debug"
            cores = 1
            processes = 1
            memory = "1500MB"
            walltime = "00:15:00"
            log_directory = "{self.folder / 'jobs'}"
            job_script_prologue = ["cd {REPO}"]
            scheduler_options = {{host = "127.0.0.1", dashboard_address = ":0"}}
            jobs = {jobs}
        """))
        return path

    def log_tail(self) -> str:
        return "\n".join((self.folder / "log" / name).read_text()[-1500:] for name in
                         ("munged.log", "slurmctld.log", "slurmd.log", "daemons.out")
                         if (self.folder / "log" / name).exists())


def _slurm_missing() -> str | None:
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "the test starts munged, slurmctld and slurmd as root"
    missing = [b for b in ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo")
               if shutil.which(b) is None]
    if missing:
        return f"not installed: {', '.join(missing)} (Debian: apt-get install slurm-wlm munge)"
    with contextlib.suppress(ImportError):
        import dask_jobqueue  # noqa: F401

        return None
    return "dask-jobqueue (the 'cluster' extra) is not installed"


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    reason = _slurm_missing()
    if reason:
        pytest.skip(f"no SLURM cluster: {reason}")
    folder = tmp_path_factory.mktemp("slurm")
    for sub in ("munge", "state", "spool", "log", "jobs"):
        (folder / sub).mkdir()
    folder.chmod(0o755)
    (folder / "munge").chmod(0o755)  # munged wants its socket's folder searchable
    key = folder / "munge" / "munge.key"
    key.write_bytes(os.urandom(128))
    key.chmod(0o400)
    host = socket.gethostname().split(".")[0]
    (folder / "slurm.conf").write_text(_SLURM_CONF.format(host=host, dir=folder, ctld_port=_free_port(),
                                                          d_port=_free_port()))
    cluster = _Slurm(folder)
    out = open(folder / "log" / "daemons.out", "w")  # noqa: SIM115
    m = folder / "munge"
    try:
        cluster.daemons.append(subprocess.Popen(
            ["munged", "--foreground", "--force", f"--socket={m / 'munge.sock'}", f"--key-file={key}",
             f"--pid-file={m / 'munged.pid'}", f"--log-file={folder / 'log' / 'munged.log'}",
             f"--seed-file={m / 'seed'}"], stdout=out, stderr=subprocess.STDOUT, env=cluster.env))
        deadline = time.monotonic() + 20
        while not (m / "munge.sock").exists():
            if time.monotonic() > deadline or cluster.daemons[0].poll() is not None:
                pytest.skip(f"munged did not start: {cluster.log_tail()}")
            time.sleep(0.2)
        conf = str(folder / "slurm.conf")
        cluster.daemons.append(subprocess.Popen(["slurmctld", "-D", "-f", conf], stdout=out,
                                                stderr=subprocess.STDOUT, env=cluster.env))
        cluster.daemons.append(subprocess.Popen(["slurmd", "-D", "-f", conf, "-N", host], stdout=out,
                                                stderr=subprocess.STDOUT, env=cluster.env))
        deadline = time.monotonic() + 60
        while "idle" not in cluster.run("sinfo", "-h", "-o", "%T", check=False):
            if time.monotonic() > deadline or any(d.poll() is not None for d in cluster.daemons):
                pytest.skip(f"slurmctld/slurmd did not start: {cluster.log_tail()}")
            time.sleep(0.5)
        yield cluster
    finally:
        with contextlib.suppress(Exception):
            jobs = cluster.jobs()
            if jobs:
                cluster.run("scancel", *jobs, check=False)
                cluster.wait_no_jobs(timeout=30)
        _stop(list(reversed(cluster.daemons)))
        out.close()


def _wait_results(out: Path, n: int, child: subprocess.Popen, timeout: float) -> set[str]:
    deadline = time.monotonic() + timeout
    while len(result_folders(out)) < n:
        assert child.poll() is None, child.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "the sweep made no progress"
        time.sleep(0.2)
    return result_folders(out)


# Four runs of a few seconds each: long enough for a job to be cancelled while it works.
LONGER_SWEEP = ["--mu-bar-over-c", "100,1000", "--lp-over-l", "2", "--seeds", "2", "--strain", "150", "--n", "16"]


@pytest.mark.slow
def test_slurm_sweep_runs_jobs_to_completion_and_cleans_up(slurm, tmp_path):
    out = tmp_path / "sweep"
    before = set((slurm.folder / "jobs").glob("*.err"))
    driver = subprocess.Popen([sys.executable, "-m", "actintrack", "sweep", *TINY_SWEEP, "--cluster", "slurm",
                               "--cluster-config", str(slurm.config(jobs=1)), "--out", str(out), "--quiet",
                               "--json", "--no-figures"], cwd=REPO, env=slurm.env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = driver.communicate(timeout=300)
    finally:
        if driver.poll() is None:
            _stop([driver])
    assert driver.returncode == 0, stderr[-3000:]
    summary = json.loads(stdout)
    assert summary["n_done"] == 2 and "SLURMCluster" in summary["executor"]
    # the work ran in the job's Dask worker (its log says it started and registered), not in the driver
    assert driver.pid not in _result_pids(out, "tasks")
    new_logs = set((slurm.folder / "jobs").glob("*.err")) - before
    assert len(new_logs) == 1
    log = new_logs.pop().read_text()
    assert "Start worker at" in log and "Registered to" in log
    slurm.wait_no_jobs(timeout=30)  # the driver cancelled its job when it finished


@pytest.mark.slow
def test_slurm_sweep_survives_a_cancelled_job(slurm, tmp_path):
    """Two worker jobs; one is cancelled with scancel while the sweep runs: the sweep still finishes."""
    out = tmp_path / "sweep"
    child = subprocess.Popen([sys.executable, "-m", "actintrack", "sweep", *LONGER_SWEEP, "--cluster", "slurm",
                              "--cluster-config", str(slurm.config(jobs=2)), "--out", str(out), "--quiet", "--json",
                              "--no-figures"], cwd=REPO, env=slurm.env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        finished = _wait_results(out, 1, child, timeout=240)
        jobs = slurm.jobs()
        assert len(jobs) == 2 and len(finished) < 4, "the cancel should land midway"
        slurm.run("scancel", jobs[0])
        stdout, stderr = child.communicate(timeout=300)
    finally:
        if child.poll() is None:
            _stop([child])
    assert child.returncode == 0, stderr[-3000:]
    summary = json.loads(stdout)
    assert summary["n_done"] == 4 and summary["n_failed"] == 0
    assert len(result_folders(out)) == 4
    # the cancelled job's worker was killed inside a task: its private staging folder is all that is
    # left of it (never published, no result.json; the next run into this folder clears it), and that
    # task was run again to completion on the other job
    left = list((out / STAGING_DIR).iterdir())
    assert len(left) <= 1 and not any((p / RESULT_FILE).exists() for p in left)
    for p in left:
        assert p.name.split(".")[0] in result_folders(out)
    logs = "".join(p.read_text() for p in (slurm.folder / "jobs").glob("*.err"))
    assert f"JOB {jobs[0]} ON" in logs and "CANCELLED" in logs  # slurmstepd's note in the cancelled job's log
    slurm.wait_no_jobs(timeout=30)


@pytest.mark.slow
def test_slurm_sweep_resumes_after_its_jobs_were_cancelled(slurm, tmp_path):
    """The only worker job is cancelled and the driver killed; the same command again finishes the rest."""
    out = tmp_path / "sweep"
    config = slurm.config(jobs=1)
    command = [sys.executable, "-m", "actintrack", "sweep", *LONGER_SWEEP, "--cluster", "slurm",
               "--cluster-config", str(config), "--out", str(out), "--quiet", "--json", "--no-figures"]
    child = subprocess.Popen(command, cwd=REPO, env=slurm.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        _wait_results(out, 1, child, timeout=240)
        slurm.run("scancel", *slurm.jobs())
        slurm.wait_no_jobs(timeout=30)
        # without workers the driver waits for them forever; the user stops it
        time.sleep(2)
        finished = result_folders(out)
        assert 1 <= len(finished) < 4, "the cancel should land midway"
        child.send_signal(signal.SIGINT)
        child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            _stop([child])
    mtimes = {name: (out / "tasks" / name / RESULT_FILE).stat().st_mtime_ns for name in finished}
    done = subprocess.run(command, cwd=REPO, env=slurm.env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout)
    assert summary["n_skipped"] == len(finished) and summary["n_done"] == 4 - len(finished)
    for name in finished:  # finished before the cancel: never touched again
        assert (out / "tasks" / name / RESULT_FILE).stat().st_mtime_ns == mtimes[name]
    assert len(result_folders(out)) == 4
    slurm.wait_no_jobs(timeout=30)
