"""SolverConfig and AnnealConfig: one set of annealer settings, NumPy scalars accepted, errors
that name the field."""

import dataclasses

import numpy as np
import pytest

import motojax as mj


def test_numpy_scalars_are_accepted_and_become_python_numbers():
    config = mj.SolverConfig(
        num_chains=np.int64(8), eps0=np.float32(0.04), trajectory_steps=np.int32(3)
    )
    assert config.num_chains == 8 and type(config.num_chains) is int
    assert config.anneal.num_chains == 8 and type(config.anneal.num_chains) is int
    assert type(config.eps0) is float and config.eps0 == pytest.approx(0.04)
    assert type(config.trajectory_steps) is int
    # the compiled program's key is the same whichever kind of number was given
    plain = mj.SolverConfig(num_chains=8, eps0=float(np.float32(0.04)), trajectory_steps=3)
    assert config.anneal == plain.anneal and hash(config.anneal) == hash(plain.anneal)
    assert mj.AnnealConfig(tol=np.float32(0.5), max_steps=np.int64(7)).max_steps == 7


def test_the_budget_lives_once_in_the_anneal_config():
    default = mj.SolverConfig()
    assert default.num_chains == default.anneal.num_chains
    custom = mj.SolverConfig(anneal=dataclasses.replace(default.anneal, max_steps=77))
    assert custom.max_steps == 77
    shortcut = mj.SolverConfig(max_steps=12, patience=3)
    assert (shortcut.anneal.max_steps, shortcut.anneal.patience) == (12, 3)
    refined = mj.AnnealConfig(num_chains=16, local_chains=8)
    few = mj.SolverConfig(anneal=refined, num_chains=4)  # fewer chains than refined: all are
    assert few.anneal.local_chains == 4


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda: mj.SolverConfig(anneal={"num_chains": 4}), ["anneal", "AnnealConfig", "dict"]),
        (lambda: mj.AnnealConfig(num_chains=np.float64(4.0)), ["num_chains", "4.0"]),
        (lambda: mj.AnnealConfig(visit=3.5), ["visit", "(1.0, 3.0)", "3.5"]),
        (lambda: mj.AnnealConfig(accept=np.float32(2.0)), ["accept", "< 1", "2.0"]),
        (lambda: mj.AnnealConfig(local_method="sgd"), ["local_method", "'sgd'", "lbfgs"]),
        (lambda: mj.SolverConfig(reach_tol=np.array([0.1, 0.2])), ["reach_tol", "single"]),
        (lambda: mj.SolverConfig(min_clearance=float("inf")), ["min_clearance", "inf"]),
    ],
)
def test_bad_settings_name_the_field_and_value(make, words):
    with pytest.raises(ValueError) as err:
        make()
    for word in words:
        assert word in str(err.value)
