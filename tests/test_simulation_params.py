"""Parameters of the simulator: validation, derived values, the automatic step, meta.json."""

import json
import math

import numpy as np
import pytest

from actintrack.errors import ActintrackError
from actintrack.tables import to_jsonable
from simulation import FLOW_PRESETS, SimulationParameterError, SimulationParams, slenderness_from_aspect_ratio
from simulation.params import AUTO_DT_FLOW_BROWNIAN, AUTO_DT_FLOW_DETERMINISTIC, AUTO_DT_RELAXATION, BETA_1


def test_slenderness_from_aspect_ratio_matches_definition():
    # c = -ln(eps^2 e): for L = 20 um, d = 8 nm, eps = 4e-4 -> 2 ln(2500) - 1
    assert slenderness_from_aspect_ratio(4e-4) == pytest.approx(2 * math.log(2500) - 1, rel=1e-14)
    p = SimulationParams.from_geometry(20.0, 8.0)
    assert p.slenderness == pytest.approx(14.6481, abs=1e-4)
    assert p.length_um == 20.0


def test_default_c_comes_from_length_and_8_nm():
    p = SimulationParams(length_um=10.0)
    assert p.slenderness == pytest.approx(slenderness_from_aspect_ratio(8e-4), rel=1e-14)
    assert SimulationParams(c=12.5).slenderness == 12.5


@pytest.mark.parametrize("kwargs, word", [
    (dict(n_points=-3), "n_points"),
    (dict(n_points=4), "n_points"),
    (dict(n_points=10.5), "n_points"),
    (dict(dt=0.0), "dt"),
    (dict(dt=-1e-6), "dt"),
    (dict(mubar=-1.0), "mubar"),
    (dict(lp_over_l=0.0), "lp_over_l"),
    (dict(lp_over_l=float("nan")), "lp_over_l"),
    (dict(c=-2.0), "c"),
    (dict(c=10.0, aspect_ratio=1e-3), "either c or aspect_ratio"),
    (dict(aspect_ratio=0.9), "aspect_ratio"),
    (dict(duration=0.0), "duration"),
    (dict(mobility="stokeslet"), "mobility"),
    (dict(flow="poiseuille"), "flow"),
    (dict(flow_matrix=[[1.0, 0.0], [0.0, 1.0]]), "traceless"),
    (dict(flow_matrix=[[1.0, 0.0, 0.0]]), "2x2"),
    (dict(seed=-1), "seed"),
    (dict(perturbation=-0.1), "perturbation"),
    (dict(initial_centerline=[[0.0, 0.0]]), "initial_centerline"),
    (dict(mubar=10.0, duration=1.0, output_interval=2.0), "output_interval"),
])
def test_bad_values_raise_one_line_errors(kwargs, word):
    with pytest.raises(SimulationParameterError) as info:
        SimulationParams(**kwargs)
    assert isinstance(info.value, ActintrackError)
    message = str(info.value)
    assert word in message and "\n" not in message


def test_params_are_frozen_and_hashable():
    p = SimulationParams(mubar=10.0, initial_centerline=[[0, 0], [1, 0], [2, 0.1]])
    with pytest.raises(Exception):
        p.mubar = 3.0  # type: ignore[misc]
    hash(p)
    assert p.initial_centerline[2] == (2.0, 0.1)


def test_flow_presets_and_general_matrix():
    assert np.array_equal(SimulationParams().flow_rate_matrix, np.array(FLOW_PRESETS["shear"]))
    p = SimulationParams(mubar=100.0, flow="compression")
    # the compressional axis of the shear with the same mubar has strain rate mubar/2
    assert p.flow_rate_matrix[0, 0] == -0.5 and p.flow_rate == pytest.approx(50.0)
    m = SimulationParams(mubar=1.0, flow_matrix=[[0.2, 1.0], [-0.3, -0.2]])
    assert m.flow == "matrix" and m.flow_rate_matrix[1, 0] == -0.3


def test_automatic_step_rules():
    c = 15.0
    relax = AUTO_DT_RELAXATION / ((c + 2) * BETA_1**4)
    assert SimulationParams(c=c).automatic_dt() == pytest.approx(relax)
    strong = 2.1e6
    assert SimulationParams(c=c, mubar=strong).automatic_dt() == pytest.approx(AUTO_DT_FLOW_DETERMINISTIC / strong)
    noisy = SimulationParams(c=c, mubar=strong, lp_over_l=1.0)
    assert noisy.automatic_dt() == pytest.approx(AUTO_DT_FLOW_BROWNIAN / strong)
    weak = SimulationParams(c=c, mubar=10.0)  # flow slower than bending: the relaxation bound wins
    assert weak.automatic_dt() == pytest.approx(relax)


def test_step_is_a_whole_fraction_of_the_output_interval():
    p = SimulationParams(c=15, mubar=1000.0, duration=5.0, output_interval=0.3, dt=3.3e-5)
    dt, per_output, n_out = p.steps()
    interval = 0.3 / 1000.0
    assert dt <= 3.3e-5 and per_output * dt == pytest.approx(interval, rel=1e-12)
    assert n_out == math.ceil(5.0 / 0.3) + 1  # covers the whole duration
    # without flow, durations are in relaxation times
    q = SimulationParams(c=15, duration=1e-3, output_interval=1e-4)
    assert q.duration_relaxation_times == 1e-3 and q.steps()[2] == 11


def test_to_dict_is_json_and_complete():
    p = SimulationParams(mubar=1e4, lp_over_l=math.inf, c=15.0, seed=7)
    d = p.to_dict()
    text = json.dumps(to_jsonable(d), allow_nan=False)
    back = json.loads(text)
    assert back["seed"] == 7 and back["lp_over_l"] == "inf"
    assert back["derived"]["c_used"] == 15.0
    assert back["derived"]["dt_used_relaxation_times"] > 0
    assert set(back) >= {"mubar", "n_points", "dt", "duration", "mobility", "flow", "length_um", "derived"}


def test_old_spelling_lp_over_L_still_works_and_warns():
    # One spelling, lp_over_l (docs/vocabulary.md); files and scripts with the old one keep working.
    with pytest.warns(DeprecationWarning, match="lp_over_L"):
        old = SimulationParams(mubar=100.0, lp_over_L=3.0)
    assert old == SimulationParams(mubar=100.0, lp_over_l=3.0)
    with pytest.warns(DeprecationWarning, match="lp_over_L"):
        assert old.lp_over_L == 3.0
    with pytest.raises(TypeError, match="lp_over_l"):
        SimulationParams(lp_over_L=3.0, lp_over_l=3.0)
    assert "lp_over_L" not in old.to_dict() and old.to_dict()["lp_over_l"] == 3.0
