"""A Brownian run answers SIGTERM promptly, and slicing the compiled calls changes nothing.

The kernel runs whole slices of steps in compiled code, where Python cannot
handle a signal; :class:`simulation.stepper.Integrator` bounds a slice's wall
time (``SLICE_SECONDS``) so that a stop request is seen within about that.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from simulation import SimulationParams, simulate, stepper
from simulation.model import DiscreteFilament, straight_state
from simulation.stepper import GaussianNoise, Integrator

REPO = Path(__file__).resolve().parents[1]


def _run(monkeypatch, slice_seconds: float, first_slice: int, kT: float, mobility: str):
    monkeypatch.setattr(stepper, "SLICE_SECONDS", slice_seconds)
    monkeypatch.setattr(stepper, "FIRST_SLICE", first_slice)
    model = DiscreteFilament(n_points=12, c=10.0, mubar=3e4, mobility=mobility, flow_matrix=[[0.0, 1.0], [0.0, 0.0]])
    noise = GaussianNoise(np.random.default_rng(3), 12) if kT > 0 else None
    integrator = Integrator(model, dt=2e-6, kT=kT, noise=noise)
    q = straight_state(12, angle_rad=0.2)
    states = []
    for n_steps in (700, 3000, 5):  # across noise chunks (2048 steps) and within one
        q = integrator.advance(q, n_steps)
        states.append(q.copy())
    return np.array(states), integrator.steps_taken


@pytest.mark.parametrize("kT, mobility", [(1.0, "local"), (0.5, "nonlocal"), (0.0, "nonlocal")],
                         ids=["brownian-local", "brownian-nonlocal", "sbdf2"])
def test_slicing_the_compiled_calls_is_bit_for_bit(monkeypatch, kT, mobility):
    # one compiled call per noise chunk (the scheme before) against slices of a few steps
    whole, steps_whole = _run(monkeypatch, float("inf"), stepper.NOISE_CHUNK, kT, mobility)
    sliced, steps_sliced = _run(monkeypatch, 1e-9, 3, kT, mobility)  # 1-step slices after the first
    assert steps_whole == steps_sliced == 3705
    np.testing.assert_array_equal(sliced, whole)  # exactly: the same operations in the same order


def test_slices_follow_the_wall_time(monkeypatch):
    monkeypatch.setattr(stepper, "SLICE_SECONDS", 0.5)
    integrator = Integrator(DiscreteFilament(n_points=8, c=10.0, mubar=0.0, mobility="local"), dt=1e-5)
    assert integrator._slice_steps() == stepper.FIRST_SLICE
    integrator._record_speed(10, 0.01)  # 1 ms a step
    assert integrator._slice_steps() == 500
    integrator._record_speed(10, 1e-7)  # very fast steps: capped at one noise chunk
    assert integrator._slice_steps() == stepper.NOISE_CHUNK
    integrator._record_speed(1, 3.0)  # a step slower than a slice: one step a call
    assert integrator._slice_steps() == 1


def test_an_in_process_sweep_exits_143_soon_after_sigterm(tmp_path):
    # The fault tests' sweep (Brownian, N = 48, mubar/c = 1 and 3, in this process): with one
    # compiled call per noise chunk and signals handled at the calls' edges, it went on
    # for more than 5 minutes after SIGTERM here (and > 60 s in CI).
    # A short run here first puts the compiled kernels in numba's cache, so that the child
    # spends its time stepping, not compiling (signals are held back while compiling).
    simulate(SimulationParams(mubar=1e3, lp_over_l=1.0, n_points=8, duration=1e-3, output_interval=5e-4, seed=1))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    argv = [sys.executable, "-m", "actintrack", "sweep", "--mu-bar-over-c", "1,3", "--lp-over-l", "2", "--seeds", "2",
            "--strain", "40", "--n", "48", "--workers", "0", "--no-figures", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 90
        while not any((out / ".staging").glob("*")):  # it is set up and simulating
            assert proc.poll() is None, proc.stderr.read().decode()[-3000:]
            assert time.monotonic() < deadline, "the run never got going"
            time.sleep(0.05)
        time.sleep(4.0)  # well inside the stepping
        sent = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
        waited = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            proc.kill()
    text = stderr.decode()
    assert proc.returncode == 143, f"rc {proc.returncode} after {waited:.1f} s: {text[-3000:]}"
    assert "terminated" in text.lower(), text[-3000:]
    # A slice is 0.2 s of stepping, so an idle machine stops in under a second; 15 s leaves
    # room for loading numba's cache and the cleanup on busy 2-core CI machines and still
    # fails the old behaviour (> 60 s in CI, > 5 min here).
    assert waited < 15.0, f"SIGTERM took {waited:.1f} s to stop the run"
