"""The package front door: ``import nn2mip`` is cheap and loads no task, gym or RL package
(checked in a fresh interpreter), the public names resolve, and the installed metadata
carries the one version and the licence."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import nn2mip

ROOT = Path(__file__).resolve().parents[1]
# the task simulators, gym, RL and plotting packages: none of them is needed to compile a model
TASK_AND_RL = ("pymunk", "gymnasium", "stable_baselines3", "mujoco", "matplotlib")


def _modules_after(code: str) -> set[str]:
    """The top-level module names a fresh interpreter holds after running ``code``."""
    probe = code + "\nimport json, sys\nprint(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_import_loads_no_task_rl_or_compiler_dependencies():
    mods = _modules_after("import nn2mip")
    assert not mods & set(TASK_AND_RL), mods & set(TASK_AND_RL)
    # the compiler's own dependencies load on first use too (nn2mip --help stays fast)
    assert not mods & {"torch", "networkx", "mip", "sympy", "numpy"}, mods & {"torch", "networkx", "mip", "numpy"}


def test_compiling_a_torch_mlp_loads_no_task_or_rl_dependencies():
    mods = _modules_after(
        "import torch, numpy as np, nn2mip\n"
        "net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))\n"
        "prog = nn2mip.compile(net, horizon=2, state_dim=2, action_dim=1, state_bounds=(-1, 1), "
        "action_bounds=(-1, 1), initial=np.zeros(2))\n"
        "prog.minimize_distance(np.ones(2))\n"
        "assert prog.solve().status == 'optimal'\n"
        "g = nn2mip.lower(net, input_bounds=(-1, 1), passes='default,lp_bounds')\n")
    assert {"torch", "mip"} <= mods  # the probe really compiled and solved
    assert not mods & set(TASK_AND_RL), mods & set(TASK_AND_RL)


def test_public_names_resolve_lazily():
    from nn2mip import ID, RELU, ZERO, Graph, lower
    from nn2mip.ir import Graph as IRGraph
    from nn2mip.lowering import lower as lowering_lower

    assert Graph is IRGraph and lower is lowering_lower and len({ID, RELU, ZERO}) == 3
    assert nn2mip.ir.Graph is Graph and set(nn2mip.__all__) <= set(dir(nn2mip))
    try:
        nn2mip.no_such_name
    except AttributeError as exc:
        assert "no_such_name" in str(exc)
    else:
        raise AssertionError("an unknown attribute must raise AttributeError")


def test_installed_metadata_has_the_one_version_and_the_licence():
    meta = distribution("nn2mip").metadata
    assert meta["Version"] == nn2mip.__version__
    assert meta["License-Expression"] == "MIT" and "LICENSE" in (meta.get_all("License-File") or [])
    assert "Copyright (c) 2026 the nn2mip developers" in (ROOT / "LICENSE").read_text()
    # dev composes the gym and rl extras instead of repeating them
    dev = [r for r in meta.get_all("Requires-Dist") if r.endswith('extra == "dev"')]
    assert any(r.startswith("nn2mip[gym,rl]") for r in dev), dev
    project = (ROOT / "pyproject.toml").read_text().split("[project]", 1)[1].split("\n[", 1)[0]
    assert 'dynamic = ["version"]' in project and not re.search(r"^version\s*=", project, re.M)
