"""Choosing a formulation by name: the registry, and a clear error for an unknown name."""

import numpy as np
import pytest
from torch import nn

import nn2mip
from nn2mip.errors import Nn2mipError
from nn2mip.formulations import FORMULATIONS, BigM, Ideal, get_formulation


def test_names_and_instances():
    assert list(FORMULATIONS)[:2] == ["bigm", "ideal"] and {"partition", "sos1", "gurobi-max"} <= set(FORMULATIONS)
    assert isinstance(get_formulation("bigm"), BigM) and isinstance(get_formulation("IDEAL"), Ideal)
    custom = Ideal(rounds=2)
    assert get_formulation(custom) is custom


def test_unknown_formulation_lists_the_choices():
    net = nn.Sequential(nn.Linear(2, 4), nn.ReLU(), nn.Linear(4, 1))
    with pytest.raises(Nn2mipError, match=r"unknown formulation 'hull'; choose one of bigm, ideal"):
        nn2mip.compile(net, input_bounds=(-1, 1), formulation="hull")
    with pytest.raises(Nn2mipError, match="choose one of"):
        nn2mip.compile(net, horizon=2, state_dim=1, action_dim=1, state_bounds=(-1, 1), formulation=None)


def test_a_custom_budget_is_used():
    net = nn.Sequential(nn.Linear(3, 16), nn.ReLU(), nn.Linear(16, 16), nn.ReLU(), nn.Linear(16, 1)).double()
    prog = nn2mip.compile(net, input_bounds=(-np.ones(3), np.ones(3)), formulation=Ideal(rounds=1))
    prog.model.objective = prog.outputs[0] + 0
    report = prog.strengthen()
    assert len(report.cuts_per_round) <= 1 and len(report.bounds) <= 2
