"""MPC MIPs from task-trained models: solver x formulation x bounds, over the horizon.

Every cell solves the same fixed problems (a dataset state to reach another dataset state, L1
cost, the model unrolled over H from the first state); per problem and configuration it
records the root bound (the LP relaxation of the model as the solver receives it: big-M's, or
after a formulation's root cuts), the final status, gap and proven bound, and the time to a
proven optimum under ``--cap``. Per cell: % proven optimal within 1 s and within 10 s, median
time to optimality, median root gap ``|optimum - root| / |optimum|`` (the optimum: the best
proven objective of any configuration on that problem). Every configuration on one problem
must agree on the optimum where two prove one: ``disagreements`` counts the exceptions.

Models (trained here in seconds, as bench/formulations.py does): ``push24`` (push_t,
DynamicsMLP hidden 12,12), ``push15`` (hidden 8,7), ``cartpole16`` (CartPole-v1, hidden 8,8,
discrete actions), ``sort3`` (the sorting GNN with 8 ReLUs, lowered for N = 3 objects, trained
in about a minute by the sorting experiments' chain, ``bench/sorting_task.py``: start scenes are
seeded resets, the goal every object at its colour's goal centre, and every push is held to the
sorting action region, one selector binary per object and step). Bounds: ``symbolic`` (the default per-step pipeline) and ``lp`` (the
default plus LP-based tightening, ``LpBounds``, on every step's graph), ``step-lp`` and
``horizon-lp`` (``compile(..., bound_budget=--bound-budget, bound_scope=step | horizon)``: LPs over
each step's window box, or over one LP of the whole unroll), ``step-milp`` and ``horizon-milp``
(the same, then ``bound_method="milp"``: MIPs over the program so far with what is left of the
budget, ``--bound-milp-time`` seconds per bound). The LP and MIP seconds count towards the time to a
proof; ``bound_report`` per row keeps what they did (big-M spread, binaries before and after).

    python bench/solve.py -o runs/solve.json --plot results/solve/solve.png     # the full grid: hours
    python bench/solve.py --models push24 --horizons 1,2,5 --problems 5 --cap 10 -o runs/solve_small.json
    python bench/solve.py --models sort3 --horizons 1,2,3,5,8 --problems 20 --cap 10 --solvers cbc
    python bench/solve.py --quick                                               # a one-minute smoke run

References (``--configs`` lists ``solver:formulation[:bounds]`` cells instead of the product of
``--solvers``, ``--formulations`` and ``--bounds``):

* ``gurobi`` (gurobipy, its size-limited licence): nn2mip's model solved by Gurobi. A model larger
  than the licence allows is a row with status ``too_large`` ("too large for the licence"), not a
  failure; without gurobipy or a licence the rows say ``unavailable``.
* ``omlt-highs``: the peer. The same trained network, start, goal, L1 cost, horizon and boxes,
  built by OMLT 1.2 (its ``ReluBigMFormulation``, or ``ReluPartitionFormulation`` with two parts
  under ``:partition``, on its own interval bounds from the input boxes; the normalisation as its
  ``OffsetScaling``): H network blocks chained in one pyomo model, solved by HiGHS through pyomo's
  appsi interface (highspy). Bounds label ``interval``.
* ``highspy``: nn2mip's model written to MPS and solved by the same highspy HiGHS that OMLT's
  route uses (``highs`` is python-mip's highsbox build, another HiGHS version).
* ``scip``: nn2mip's model (with the formulation's root cuts, e.g. ``ideal``'s) written to MPS and
  solved by SCIP through PySCIPOpt (the ``scip`` extra), whose dual bound at a time limit is the
  bound of its open nodes (proven); the cut loop's seconds count towards the proof.

Every solve runs on one thread at the relative gap ``--gap`` (1e-4, the solvers' default). Every
returned plan is rolled through the torch model: ``plan_cost`` is its true L1 cost, and a plan
whose cost differs from the solver's objective counts in ``plan_mismatches``. ``references``
summarises per horizon the time ratios the targets ask for: the best open-source configuration
over Gurobi on the problems Gurobi solves, and nn2mip over OMLT on the same solver.

    python bench/solve.py --models push24 --horizons 1,2,3,5 --problems 6 --cap 20 \
        --configs cbc:bigm,cbc:sos1,highs:bigm,highspy:bigm,gurobi:bigm,omlt-highs:bigm \
        -o results/solve/push24_refs_h1235.json --plot results/solve/push24_refs_h1235.png
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/sorting_task.py, bench/formulations.py
from formulations import push_problems as problems  # noqa: E402  (dataset start/goal pairs, 10 % margin boxes)

MODELS = {"push24": ("push_t", (12, 12)), "push15": ("push_t", (8, 7)), "cartpole16": ("cartpole", (8, 8))}
SORTING_MODELS = {"sort3": 3}  # name -> objects the sorting GNN is lowered for


def train(task: str, hidden, transitions: int, seconds: float, seed: int = 0, epochs: int | None = None):
    """A DynamicsMLP fitted to random ``task`` data for about ``seconds`` (or exactly ``epochs``
    epochs: the same model in every run); with its dataset and the epochs trained."""
    from nn2mip.envs.collect import collect
    from nn2mip.train import train_dynamics

    ds = collect(task, transitions=transitions, seed=seed, progress=False)
    if epochs is None:
        t0 = time.perf_counter()
        train_dynamics(ds, hidden=hidden, epochs=1, rollout=2, progress=False, seed=seed)
        epochs = max(1, int(seconds / max(time.perf_counter() - t0, 1e-3)))
    model, _ = train_dynamics(ds, hidden=hidden, epochs=epochs, rollout=2, progress=False, seed=seed)
    return model.double().eval(), ds, epochs


def step_passes_for(bounds: str):
    from nn2mip.passes import LpBounds, step_passes

    if bounds == "symbolic":
        return None
    if bounds == "lp":
        return [*step_passes(), LpBounds()]
    if bounds in BUDGET_BOUNDS:  # the default passes, then bound_budget's LPs (and MIPs)
        return None
    raise SystemExit(f"unknown bounds setting {bounds!r}; choose symbolic, lp, {', '.join(BUDGET_BOUNDS)}")


#: seconds of LP bound tightening per build for the step-lp / horizon-lp settings (--bound-budget)
BOUND_BUDGET = [5.0]
#: seconds per bound MIP for step-milp / horizon-milp (--bound-milp-time)
BOUND_MILP_TIME = [0.5]
#: the bounds settings that run compile's bound_budget: "<scope>-<method>"
BUDGET_BOUNDS = ("step-lp", "horizon-lp", "step-milp", "horizon-milp")


OPEN_SOURCE = ("cbc", "highs", "highspy", "cbc-warm", "scip")  # nn2mip's model on an open-source solver
PEERS = ("omlt-highs",)
NN2MIP_SOLVERS = ("cbc", "highs", "gurobi", "highspy", "cbc-warm", "scip")
#: solvers that read nn2mip's model (built on CBC, root cuts included) from an MPS file
FILE_SOLVERS = ("highspy", "scip")
#: "cbc-warm": CBC as the MPC planner can run it, from an MPPI plan (its seconds count towards the
#: proof) with root cuts and heuristics off (the plan is the incumbent; CBC only branches)
WARM_OPTIONS = {"cuts": 0, "cbc:heur": "off"}


def build(model, problem, H, boxes, formulation, bounds, action_values, lower_options=None, region=None,
          solver="cbc"):
    """The problem's MIP; ``lower_options`` go to ``nn2mip.compile`` (the GNN's ``n_objects``),
    ``region`` (a sorting action region) adds its rows (``sorting_task.add_region``)."""
    import nn2mip

    y0, goal = problem
    sb, ab = boxes
    c0 = time.perf_counter()
    prog = nn2mip.compile(model, horizon=H, state_dim=y0.size, action_dim=ab[0].size, state_bounds=sb,
                          action_bounds=ab, action_values=action_values, initial=y0, formulation=formulation,
                          step_passes=step_passes_for(bounds), solver="cbc" if solver in (*FILE_SOLVERS, "cbc-warm") else solver,
                          **(budget_options(bounds) if bounds in BUDGET_BOUNDS else {}), **(lower_options or {}))
    prog.minimize_distance(goal, norm="l1")
    if region is not None:
        from sorting_task import add_region

        add_region(prog, region, y0)
    return prog, time.perf_counter() - c0


def budget_options(bounds: str) -> dict:
    """compile's keywords for a ``<scope>-<method>`` bounds setting."""
    scope, method = bounds.split("-")
    opts = {"bound_budget": BOUND_BUDGET[0], "bound_scope": scope}
    if method == "milp":
        opts.update(bound_method="milp", bound_milp_time=BOUND_MILP_TIME[0])
    return opts


def bigm_spread_of(prog) -> float:
    """The sum of ``u - l`` over the program's ReLUs that need a binary (the big-M spread)."""
    from nn2mip.program.step_bounds import bigm_spread

    return round(sum(bigm_spread(g)[1] for g in getattr(prog, "graphs", None) or [prog.graph]), 4)


def bound_summary(prog) -> dict | None:
    """What the bound tightening did in a build (``prog.bound_report`` without its steps)."""
    rep = prog.bound_report
    if rep is None:
        return None
    d = rep.as_dict()
    d.pop("steps")
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in d.items()}


def root_bound(prog, time_limit: float) -> float | None:
    """The LP relaxation the solver starts from: after the formulation's root cuts, if any."""
    if prog.formulation.keeps_rows:
        rep = prog.strengthen(time_limit)
        if rep is not None and rep.root_bound is not None:
            return float(rep.root_bound)
    if prog.model.solver_name.upper() != "CBC":  # python-mip's HiGHS model has no copy: its LP via MPS
        from nn2mip.solvers.solve import lp_relaxation_bound

        value = lp_relaxation_bound(prog.model, time_limit)
        return float(value) if np.isfinite(value) else None
    with _quiet_stdout():  # CBC's copy logs its LP to file descriptor 1
        m = prog.model.copy()
        m.verbose = 0
        m.optimize(relax=True)
    return float(m.objective_value) if m.objective_value is not None else None


class _quiet_stdout:
    def __enter__(self):
        sys.stdout.flush()
        self._saved = os.dup(1)
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)

    def __exit__(self, *exc):
        os.dup2(self._saved, 1)
        os.close(self._saved)
        os.close(self._null)


def _fin(v):
    return float(v) if v is not None and np.isfinite(v) else None


def mppi_plan(model, problem, H, boxes, seed: int = 0):
    """An MPPI plan of the problem (1000 samples, 5 iterations) and its seconds."""
    from nn2mip.control.costs import Cost
    from nn2mip.control.sampling import MPPI

    y0, goal = problem
    _, (alo, ahi) = boxes
    t0 = time.perf_counter()
    mp = MPPI(model, horizon=H, state_dim=y0.size, action_dim=len(alo), history=1, action_low=alo, action_high=ahi,
              cost=Cost(norm="l1"), samples=1000, iterations=5, seed=seed)
    plan = mp.plan((y0[None], np.zeros((0, len(alo)))), goal)
    return plan, time.perf_counter() - t0


def solve_one(prog, solver: str, cap: float, gap: float = 1e-4, warm_start=None, options=None,
              threads: int = 1) -> dict:
    """nn2mip's solve on one thread; Gurobi's size-limited licence refusing the model is status
    ``too_large``, a missing gurobipy or licence ``unavailable`` (neither is a solver failure)."""
    from nn2mip.errors import SolverError

    if solver == "highspy":
        return solve_highspy(prog, cap, gap)
    if solver == "scip":
        return solve_scip(prog, cap, gap)
    c0, t0 = time.process_time(), time.perf_counter()
    try:
        if solver == "gurobi":
            from nn2mip.solvers import gurobi

            m = prog.model
            gurobi.env()  # SolverError when gurobipy or its licence is missing
            gurobi.check_fits(m.num_cols, m.num_rows, m.num_int)
        sol = prog.solve(solver=solver, time_limit=cap, gap=gap, threads=threads, warm_start=warm_start,
                         solver_options=options)
    except SolverError as exc:
        text = str(exc)
        status = "too_large" if "size-limited" in text else "unavailable" if solver == "gurobi" else None
        if status is None:
            raise
        return {"status": status, "objective": None, "bound": None, "gap": None, "wall_s": None, "cpu_s": None,
                "binaries": prog.stats["binaries"], "note": "too large for the licence" if status == "too_large"
                else text[:200]}
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    acts = None if sol.actions is None or not np.all(np.isfinite(sol.actions)) else sol.actions.tolist()
    return {"status": sol.status, "objective": _fin(sol.objective), "bound": _fin(sol.best_bound),
            "gap": _fin(sol.gap), "bound_source": getattr(sol, "bound_source", None),
            "wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "binaries": prog.stats["binaries"], "actions": acts,
            # LP bound tightening is part of the time to a proof (it runs before the solve)
            "bounds_s": round(prog.bound_report.seconds, 3) if prog.bound_report is not None else 0.0,
            "bound_report": bound_summary(prog), "bigm_spread": bigm_spread_of(prog)}


def solve_highspy(prog, cap: float, gap: float) -> dict:
    """nn2mip's model (built on CBC) written to MPS and solved by highspy: the HiGHS build that
    OMLT's route runs, so the two models meet the same solver binary."""
    import tempfile

    import highspy

    from nn2mip.solvers.io import write_model

    m = prog.model
    with tempfile.TemporaryDirectory(prefix="solve-bench-") as tmp:
        path = os.path.join(tmp, "model.mps")
        write_model(m, path)
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        h.readModel(path)
    from nn2mip.solvers.highs import highspy_threads_option

    # one thread where this process's HiGHS scheduler allows it (it is fixed by the first run:
    # after an earlier run with another count, asking for 1 makes HiGHS refuse the run)
    opts = {**highspy_threads_option(1), "time_limit": float(cap), "mip_rel_gap": float(gap)}
    for key, val in opts.items():
        h.setOptionValue(key, val)
    const = float(m.objective_const)  # MPS keeps no objective constant: added back
    c0, t0 = time.process_time(), time.perf_counter()
    ran = h.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if ran == highspy.HighsStatus.kError:
        raise RuntimeError(f"highspy's run failed (model status {h.getModelStatus()})")
    st, info = h.getModelStatus(), h.getInfo()
    has_x = info.primal_solution_status == 2  # kSolutionStatusFeasible
    status = ("optimal" if st == highspy.HighsModelStatus.kOptimal else
              "infeasible" if st == highspy.HighsModelStatus.kInfeasible else
              ("feasible" if has_x else "no_solution") if st == highspy.HighsModelStatus.kTimeLimit else None)
    if status is None:  # becomes an error row
        raise RuntimeError(f"highspy stopped with model status {st}")
    obj = info.objective_function_value + const if has_x else None
    bound = info.mip_dual_bound + const if np.isfinite(info.mip_dual_bound) else None
    acts = None
    if has_x:
        x = np.asarray(h.getSolution().col_value)
        idx = np.vectorize(lambda v: v.idx if hasattr(v, "idx") else -1)(prog.actions)
        acts = np.where(idx >= 0, x[np.maximum(idx, 0)], prog.actions.astype(object)).astype(float).tolist()
    return {"status": status, "objective": _fin(obj), "bound": _fin(bound),
            "gap": _fin(info.mip_gap) if has_x else None, "bound_source": "solver" if bound is not None else "",
            "wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "binaries": prog.stats["binaries"], "actions": acts}


def solve_scip(prog, cap: float, gap: float) -> dict:
    """nn2mip's model (built on CBC, with the formulation's root cuts) written to MPS and solved by
    SCIP through PySCIPOpt on one thread: SCIP's dual bound is proven (it reports the bound of its
    open nodes at a time limit). The cut loop's seconds count towards the proof (``bounds_s``)."""
    import tempfile

    import pyscipopt

    from nn2mip.solvers.io import write_model

    cut_s = 0.0
    if prog.formulation.keeps_rows:
        rep = prog.strengthen(cap)
        cut_s = rep.seconds if rep is not None else 0.0
    m = prog.model
    with tempfile.TemporaryDirectory(prefix="solve-bench-") as tmp:
        path = os.path.join(tmp, "model.mps")
        write_model(m, path)
        s = pyscipopt.Model()
        s.hideOutput()
        s.readProblem(path)
    s.setParam("limits/time", max(float(cap) - cut_s, 0.01))
    s.setParam("limits/gap", float(gap))
    s.setParam("parallel/maxnthreads", 1)
    s.setParam("lp/threads", 1)
    const = float(m.objective_const)  # MPS keeps no objective constant: added back
    c0, t0 = time.process_time(), time.perf_counter()
    s.optimize()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    st = s.getStatus()
    has_x = s.getNSols() > 0
    status = ("optimal" if st in ("optimal", "gaplimit") else "infeasible" if st == "infeasible" else
              ("feasible" if has_x else "no_solution") if st == "timelimit" else None)
    if status is None:  # becomes an error row
        raise RuntimeError(f"SCIP stopped with status {st!r}")
    obj = s.getObjVal() + const if has_x else None
    dual = s.getDualbound()
    bound = dual + const if np.isfinite(dual) and abs(dual) < 1e19 else None
    acts = None
    if has_x:
        best = s.getBestSol()
        by_name = {v.name: v for v in s.getVars()}
        acts = np.vectorize(lambda v: s.getSolVal(best, by_name[v.name]) if hasattr(v, "name") else float(v),
                            otypes=[float])(prog.actions).tolist()
    return {"status": status, "objective": _fin(obj), "bound": _fin(bound),
            "gap": _fin(s.getGap()) if has_x else None, "bound_source": "solver" if bound is not None else "",
            "wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "binaries": prog.stats["binaries"], "actions": acts,
            "bounds_s": round(cut_s + (prog.bound_report.seconds if prog.bound_report is not None else 0.0), 3)}


# ---------------------------------------------------------------- the peer: OMLT on the same problem
def omlt_network(model, in_lo, in_hi):
    """OMLT's NetworkDefinition of a ReLU ``DynamicsMLP`` (history 1, no input map): its dense
    layers as they are and its normalisation as OMLT's ``OffsetScaling``, with the unscaled input
    box ``[in_lo, in_hi]`` (from which OMLT derives its interval bounds)."""
    from omlt.neuralnet import NetworkDefinition
    from omlt.neuralnet.layer import DenseLayer, InputLayer
    from omlt.scaling import OffsetScaling
    from torch import nn

    if getattr(model, "input_map", None) is not None or getattr(model, "history", 1) != 1 or model.gated:
        raise SystemExit("the OMLT route takes a ReLU DynamicsMLP with history 1 and no input map")
    vec = lambda t: [float(v) for v in t.detach().double().cpu().numpy()]  # noqa: E731
    scaler = OffsetScaling(offset_inputs=vec(model.in_mean), factor_inputs=vec(model.in_std),
                           offset_outputs=vec(model.out_mean), factor_outputs=vec(model.out_std))
    net = NetworkDefinition(scaling_object=scaler,
                            unscaled_input_bounds={i: (float(a), float(b)) for i, (a, b) in enumerate(zip(in_lo, in_hi))})
    prev = InputLayer([len(in_lo)])
    net.add_layer(prev)
    mods = list(model.net)
    for k, mod in enumerate(mods):
        if isinstance(mod, nn.Linear):
            relu = k + 1 < len(mods) and isinstance(mods[k + 1], nn.ReLU)
            W = mod.weight.detach().double().cpu().numpy()
            layer = DenseLayer(prev.output_size, [W.shape[0]], W.T.copy(), mod.bias.detach().double().cpu().numpy(),
                               activation="relu" if relu else "linear")
            net.add_layer(layer)
            net.add_edge(prev, layer)
            prev = layer
    return net


class OmltMpc:
    """The MPC problem of :func:`build` written with OMLT: ``x[t+1] = x[t] + f(x[t], u[t])``
    (the residual model) through one OMLT block per step, ``x[0]`` fixed, predicted states in
    the state box, actions in the action box, minimise ``sum_t |x[t+1] - goal|_1`` over
    ``t = 0..H-1``. Step 0's block gets the fixed start as its state bounds (what a careful
    OMLT user would give); later steps the state box. The model goes into appsi's persistent
    HiGHS at build time, so :meth:`solve` times the solve alone, as nn2mip's rows are already
    in its solver when ``prog.solve`` starts."""

    def __init__(self, model, problem, H, boxes, formulation="bigm", gap=1e-4):
        import pyomo.environ as pyo
        from omlt import OmltBlock
        from omlt.neuralnet import ReluBigMFormulation, ReluPartitionFormulation
        from pyomo.contrib.appsi.solvers import Highs

        from nn2mip.solvers.highs import highspy_threads_option

        t0 = time.perf_counter()
        y0, goal = (np.asarray(v, dtype=float) for v in problem)
        (slo, shi), (alo, ahi) = boxes
        n, a = y0.size, len(alo)
        if formulation == "bigm":
            make = ReluBigMFormulation
        elif formulation == "partition":
            make = ReluPartitionFormulation  # OMLT's default split: two parts per unit, sorted weights
        else:
            raise SystemExit(f"OMLT offers formulations bigm and partition here, not {formulation!r}")
        first = omlt_network(model, np.concatenate([y0, alo]), np.concatenate([y0, ahi]))
        later = omlt_network(model, np.concatenate([slo, alo]), np.concatenate([shi, ahi])) if H > 1 else None
        m = pyo.ConcreteModel()
        m.T, m.S, m.N, m.A = pyo.RangeSet(0, H - 1), pyo.RangeSet(1, H), pyo.RangeSet(0, n - 1), pyo.RangeSet(0, a - 1)
        m.x = pyo.Var(pyo.RangeSet(0, H), m.N)
        for i in range(n):
            m.x[0, i].fix(float(y0[i]))
            for t in range(1, H + 1):
                m.x[t, i].setlb(float(slo[i]))
                m.x[t, i].setub(float(shi[i]))
        m.u = pyo.Var(m.T, m.A, bounds=lambda _, t, j: (float(alo[j]), float(ahi[j])))
        m.step = OmltBlock(m.T)
        for t in range(H):
            m.step[t].build_formulation(make(first if t == 0 else later))
        m.link_x = pyo.Constraint(m.T, m.N, rule=lambda m, t, i: m.step[t].inputs[i] == m.x[t, i])
        m.link_u = pyo.Constraint(m.T, m.A, rule=lambda m, t, j: m.step[t].inputs[n + j] == m.u[t, j])
        residual = bool(getattr(model, "residual", True))
        m.dyn = pyo.Constraint(m.T, m.N, rule=lambda m, t, i: m.x[t + 1, i] == (m.x[t, i] if residual else 0)
                               + m.step[t].outputs[i])
        m.e = pyo.Var(m.S, m.N, within=pyo.NonNegativeReals)
        m.e_hi = pyo.Constraint(m.S, m.N, rule=lambda m, t, i: m.e[t, i] >= m.x[t, i] - float(goal[i]))
        m.e_lo = pyo.Constraint(m.S, m.N, rule=lambda m, t, i: m.e[t, i] >= float(goal[i]) - m.x[t, i])
        m.cost = pyo.Objective(expr=sum(m.e[t, i] for t in m.S for i in m.N), sense=pyo.minimize)
        self.opt = Highs()
        self.opt.config.load_solution = False
        self.opt.config.stream_solver = False
        self.opt.config.mip_gap = float(gap)
        self.opt.highs_options = highspy_threads_option(1)  # {} where the scheduler runs another count
        self.opt.set_instance(m)
        self.model, self.H, self.a = m, H, a
        self.binaries = sum(1 for v in m.component_data_objects(pyo.Var) if v.is_binary() and not v.fixed)
        self.build_seconds = time.perf_counter() - t0

    def solve(self, cap: float) -> dict:
        import pyomo.environ as pyo
        from pyomo.contrib.appsi.base import TerminationCondition as TC

        self.opt.config.time_limit = float(cap)
        c0, t0 = time.process_time(), time.perf_counter()
        res = self.opt.solve(self.model)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        tc = res.termination_condition
        obj, bound = _fin(res.best_feasible_objective), _fin(res.best_objective_bound)
        status = {TC.optimal: "optimal", TC.infeasible: "infeasible"}.get(tc)
        if status is None:
            if tc != TC.maxTimeLimit:  # becomes an error row
                raise RuntimeError(f"HiGHS (appsi) on OMLT's model stopped with {tc}")
            status = "feasible" if obj is not None else "no_solution"
        acts = None
        if obj is not None:
            res.solution_loader.load_vars()
            acts = [[float(pyo.value(self.model.u[t, j])) for j in range(self.a)] for t in range(self.H)]
        gap = abs(obj - bound) / max(abs(obj), 1e-9) if obj is not None and bound is not None else None
        return {"status": status, "objective": obj, "bound": bound if status in ("optimal", "feasible") else None,
                "gap": gap, "bound_source": "solver" if bound is not None else "", "wall_s": round(wall, 3),
                "cpu_s": round(cpu, 3), "binaries": self.binaries, "actions": acts}

    def root_bound(self) -> float | None:
        """OMLT's LP relaxation (its interval big-M), on a fresh HiGHS."""
        import pyomo.environ as pyo
        from pyomo.contrib.appsi.base import TerminationCondition as TC
        from pyomo.contrib.appsi.solvers import Highs

        from nn2mip.solvers.highs import highspy_threads_option

        lp = self.model.clone()
        pyo.TransformationFactory("core.relax_integer_vars").apply_to(lp)
        opt = Highs()
        opt.config.load_solution = False
        opt.highs_options = highspy_threads_option(1)
        res = opt.solve(lp)
        return _fin(res.best_feasible_objective) if res.termination_condition == TC.optimal else None


def plan_cost(model, problem, actions) -> float:
    """The true L1 cost of ``actions`` (H, m) under the torch model from the problem's start."""
    from nn2mip.control.rollout import predict

    y0, goal = problem
    acts = np.asarray(actions, float)
    states = predict(model, np.asarray(y0, float)[None], np.zeros((0, acts.shape[-1])), acts)[1:]
    return float(np.abs(states - np.asarray(goal, float)).sum())


# ---------------------------------------------------------------- the grid
def cell_summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["status"] == "optimal"]
    gaps = [r["root_gap"] for r in rows if r.get("root_gap") is not None]
    total = lambda r: r["wall_s"] + r.get("bounds_s", 0.0)  # noqa: E731
    times = sorted(total(r) for r in ok)
    n = max(len(rows), 1)
    return {"problems": len(rows), "proven_within_1s": sum(total(r) <= 1 for r in ok) / n,
            "proven_within_10s": sum(total(r) <= 10 for r in ok) / n, "proven": len(ok) / n,
            "median_time_to_optimal_s": float(np.median(times)) if len(ok) == len(rows) and rows else None,
            "median_root_gap": float(np.median(gaps)) if gaps else None,
            "median_final_gap": float(np.median([r["gap"] for r in rows if r["gap"] is not None]))
            if any(r["gap"] is not None for r in rows) else None,
            "median_binaries": float(np.median([r["binaries"] for r in rows])) if rows else None}


def parse_configs(args) -> list[tuple[str, str, str]]:
    """``(formulation, bounds, solver)`` cells: ``--configs`` or the product of the lists (minus
    the formulation/solver pairs a formulation refuses)."""
    from nn2mip.formulations import FORMULATIONS, get_formulation

    bounds = args.bounds.split(",")
    if args.configs:
        out = []
        for item in args.configs.split(","):
            parts = item.split(":")
            if len(parts) not in (2, 3):
                raise SystemExit(f"--configs entries are solver:formulation[:bounds], got {item!r}")
            s, f = parts[0], parts[1]
            b = parts[2] if len(parts) == 3 else ("interval" if s in PEERS else bounds[0])
            if s not in NN2MIP_SOLVERS + PEERS:
                raise SystemExit(f"unknown solver {s!r} in --configs; choose from {NN2MIP_SOLVERS + PEERS}")
            if s in PEERS and f not in ("bigm", "partition"):
                raise SystemExit(f"{s} builds OMLT's bigm or partition, not {f!r}")
            if s not in PEERS:
                get_formulation(f).check_solver("cbc" if s in (*FILE_SOLVERS, "cbc-warm") else s)
            out.append((f, b, s))
        return out
    forms = list(FORMULATIONS) if args.formulations == "all" else args.formulations.split(",")
    out = []
    for f in forms:
        for b in bounds:
            for s in args.solvers.split(","):
                if s in PEERS:
                    if f in ("bigm", "partition") and b == bounds[0]:
                        out.append((f, "interval", s))
                    continue
                try:
                    get_formulation(f).check_solver("cbc" if s in (*FILE_SOLVERS, "cbc-warm") else s)
                except Exception:  # e.g. gurobi-max on CBC: not a cell
                    continue
                out.append((f, b, s))
    return out


def solve_config(model, problem, H, boxes, values, conf, args, lower=None, region=None) -> dict:
    f, b, s = conf
    if s in PEERS:
        peer = OmltMpc(model, problem, H, boxes, f, gap=args.gap)
        rec = peer.solve(args.cap)
        return {**rec, "root": peer.root_bound(), "compile_s": round(peer.build_seconds, 3)}
    if s in PEERS and region is not None:
        raise SystemExit("OMLT's route has no sorting region")
    prog, compile_s = build(model, problem, H, boxes, f, b, values, lower, region, solver=s)
    if s == "cbc-warm":
        if values is not None or region is not None:
            raise SystemExit("cbc-warm's MPPI warm start plans continuous actions without a region")
        plan, plan_s = mppi_plan(model, problem, H, boxes)
        rec = solve_one(prog, "cbc", args.cap, args.gap, warm_start=plan, options=WARM_OPTIONS,
                        threads=getattr(args, "threads", 1))
        rec["bounds_s"] = round(rec.get("bounds_s", 0.0) + plan_s, 3)
        rec["warm_s"] = round(plan_s, 3)
    else:
        rec = solve_one(prog, s, args.cap, args.gap, threads=getattr(args, "threads", 1))
    root = None
    if rec["status"] not in ("too_large", "unavailable") and f != "gurobi-max":  # its max_ rows are not in an LP
        root = root_bound(prog, min(args.cap, 5.0))
    return {**rec, "root": root, "compile_s": round(compile_s, 3)}


def check_problem(recs, gap: float) -> tuple[float | None, int, int]:
    """``(optimum, disagreements, bound violations)`` of one problem's rows: two proven optima
    must agree within the gap asked for, and no row's proven bound may lie above another row's
    feasible plan (checked on the plans' true costs)."""
    proven = [r["objective"] for _, r in recs if r["status"] == "optimal" and r["objective"] is not None]
    opt = min(proven) if proven else None
    tol = lambda v: (gap + 1e-6) * max(1.0, abs(v))  # noqa: E731
    dis = sum(abs(p - opt) > tol(opt) for p in proven) if proven else 0
    feas = [r.get("plan_cost") for _, r in recs if r.get("plan_cost") is not None]
    best = min(feas) if feas else None
    bad = sum(1 for _, r in recs if best is not None and r.get("bound") is not None
              and r["status"] in ("optimal", "feasible", "no_solution") and r["bound"] > best + 1e-6 * max(1.0, abs(best)))
    return opt, int(dis), int(bad)


def one_thread_highspy() -> None:
    """Start highspy's thread scheduler with one thread. The first run in a process fixes it, and
    a later run asking for another count fails ("the scheduler has already been initialized"):
    nn2mip's LP bounds run highspy with the default, so the bench sets it first."""
    try:
        import highspy  # noqa: F401
    except ImportError:
        return
    from nn2mip.solvers.highs import highspy_threads_option

    highspy_threads_option(1)  # its probe run is the scheduler's first


def run(args) -> dict:
    configs = parse_configs(args)
    one_thread_highspy()
    result = {"machine": {"platform": platform.platform(), "python": platform.python_version(),
                          "cpus": os.cpu_count(), "load_1min": os.getloadavg()[0]},
              "settings": {k: v for k, v in vars(args).items() if k not in ("output", "plot")},
              "versions": versions(), "configs": ["/".join(c) for c in configs], "models": {},
              "cells": [], "problems": []}
    for name in args.models.split(","):
        lower, region, values = None, None, None
        if name in SORTING_MODELS:
            from sorting_task import sorting_task

            st = sorting_task(SORTING_MODELS[name], args.problems, quick=args.quick)
            model, probs, sb, ab = st.model, st.problems, st.state_bounds, st.action_bounds
            lower, region = {"n_objects": st.n_objects}, st.region
            result["models"][name] = {"task": "sorting", "relus": st.relus, "n_objects": st.n_objects, **st.info}
        elif name in MODELS:
            task, hidden = MODELS[name]
            model, ds, epochs = train(task, hidden, args.transitions, args.train_seconds, epochs=args.train_epochs)
            probs, sb, ab = problems(ds, args.problems, 0)
            if task == "cartpole":
                values, ab = [0.0, 1.0], (np.zeros(1), np.ones(1))
            result["models"][name] = {"task": task, "hidden": list(hidden), "relus": int(sum(hidden)),
                                      "epochs": epochs}
        else:
            raise SystemExit(f"unknown model {name!r}; choose from {', '.join([*MODELS, *SORTING_MODELS])}")
        for H in [int(h) for h in args.horizons.split(",")]:
            cells: dict = {}
            for k, problem in enumerate(probs):
                recs = []
                for j in range(len(configs)):  # the order rotates: a shared machine's load falls on all alike
                    conf = configs[(k + j) % len(configs)]
                    if conf[2] in PEERS and (values is not None or region is not None):
                        continue  # OMLT's route takes continuous actions without a region only
                    try:
                        rec = solve_config(model, problem, H, (sb, ab), values, conf, args, lower, region)
                    except Exception as exc:  # a refusal is a row
                        rec = {"status": "error", "objective": None, "bound": None, "gap": None,
                               "wall_s": None, "binaries": None, "root": None,
                               "error": f"{type(exc).__name__}: {exc}"}
                    acts = rec.pop("actions", None)
                    if acts is not None and values is None:
                        rec["plan_cost"] = plan_cost(model, problem, acts)
                        rec["plan_mismatch"] = (rec["objective"] is not None and abs(rec["plan_cost"] - rec["objective"])
                                                > 1e-5 * max(1.0, abs(rec["objective"])))
                    recs.append(({"formulation": conf[0], "bounds": conf[1], "solver": conf[2]}, rec))
                recs.sort(key=lambda kr: configs.index(tuple(kr[0].values())))
                opt, dis, bad = check_problem(recs, args.gap)
                result["problems"].append({"model": name, "horizon": H, "problem": k, "optimum": opt,
                                           "disagreements": dis, "bound_violations": bad,
                                           "plan_mismatches": sum(bool(r.get("plan_mismatch")) for _, r in recs)})
                for key, r in recs:
                    r["root_gap"] = (abs(opt - r["root"]) / max(abs(opt), 1e-9)
                                     if opt is not None and r.get("root") is not None else None)
                    cells.setdefault(tuple(key.values()), []).append(r)
            for (f, b, s), rows in cells.items():
                rows_ok = [r for r in rows if r["status"] not in ("error", "too_large", "unavailable")]
                cell = {"model": name, "horizon": H, "formulation": f, "bounds": b, "solver": s,
                        "errors": [r["error"] for r in rows if r["status"] == "error"][:2],
                        "too_large_for_licence": sum(r["status"] == "too_large" for r in rows),
                        "unavailable": sum(r["status"] == "unavailable" for r in rows),
                        **cell_summary(rows_ok), "rows": rows}
                result["cells"].append(cell)
                print(f"{name} H={H} {f:>9} {b:>8} {s:>10}: proven {cell['proven']:.0%} "
                      f"(1 s {cell['proven_within_1s']:.0%}, 10 s {cell['proven_within_10s']:.0%}), "
                      f"root gap {cell['median_root_gap']}, median t* {cell['median_time_to_optimal_s']}",
                      file=sys.stderr, flush=True)
    result["references"] = references(result, args.cap)
    result["root_gap_ratios"] = root_gap_ratios(result)
    return result


def _times(result, name, H, conf, cap, clock="wall_s"):
    """Per problem ``(seconds, proven)``: the ``clock`` (wall_s or cpu_s) a solve took and whether
    it proved the optimum; a solve that did not is a lower bound on the time to optimality (a
    row without a time, e.g. too large for the licence, counts as ``cap``)."""
    cell = next((c for c in result["cells"] if c["model"] == name and c["horizon"] == H
                 and (c["formulation"], c["bounds"], c["solver"]) == conf), None)
    if cell is None:
        return None
    return [(r.get(clock) if r.get(clock) is not None else cap, r["status"] == "optimal") for r in cell["rows"]]


def _ratio(num, den, keep):
    """Ratios num/den of ``(seconds, proven)`` pairs over the problems in ``keep`` where at least
    one side proved the optimum (two unproven solves say nothing about times to optimality:
    counted as ``both_unproven``): geometric mean, median, min, max, and how many are censored
    (an unproven numerator makes that ratio a lower bound, an unproven denominator an upper one)."""
    both = [(a, b) for i, (a, b) in enumerate(zip(num, den)) if i in keep]
    pairs = [(a, b) for a, b in both if a[1] or b[1]]
    if not both:
        return None
    out = {"problems": len(pairs), "both_unproven": len(both) - len(pairs), "geomean": None, "median": None,
           "min": None, "max": None, "censored": int(sum(not (a[1] and b[1]) for a, b in pairs)),
           "numerator_unproven": int(sum(not a[1] for a, _ in pairs)),
           "denominator_unproven": int(sum(not b[1] for _, b in pairs))}
    if pairs:
        r = np.array([a[0] / max(b[0], 1e-3) for a, b in pairs])
        out.update(geomean=float(np.exp(np.mean(np.log(r)))), median=float(np.median(r)), min=float(r.min()),
                   max=float(r.max()))
    return out


def _median_of(result, name, H, conf, key):
    cell = next(c for c in result["cells"] if c["model"] == name and c["horizon"] == H
                and (c["formulation"], c["bounds"], c["solver"]) == conf)
    vals = [r[key] for r in cell["rows"] if r.get(key) is not None]
    return float(np.median(vals)) if vals else None


def references(result, cap) -> list[dict]:
    """Per model and horizon: the best open-source configuration (most proofs, then the least
    total time with unproven problems at ``cap``) against Gurobi on big-M, on the problems Gurobi
    proved; and nn2mip against OMLT on the same solver (big-M both; nn2mip on highspy, the
    binary OMLT's route runs, and on python-mip's HiGHS), on every problem. Wall-clock ratios,
    and CPU-time ones (``_cpu``: what a loaded machine distorts less); an unproven solve enters
    with the time it ran (the cap, on the wall clock), a bound on its time to optimality."""
    out = []
    for name in result["models"]:
        for H in sorted({c["horizon"] for c in result["cells"] if c["model"] == name}):
            confs = [(c["formulation"], c["bounds"], c["solver"]) for c in result["cells"]
                     if c["model"] == name and c["horizon"] == H]
            times = {conf: _times(result, name, H, conf, cap) for conf in confs}
            cpu = {conf: _times(result, name, H, conf, cap, "cpu_s") for conf in confs}
            score = lambda ts: (-sum(ok for _, ok in ts), sum(t for t, _ in ts))  # noqa: E731
            open_src = [c for c in confs if c[2] in OPEN_SOURCE]
            best = min(open_src, key=lambda c: score(times[c])) if open_src else None
            gur = next((c for c in confs if c[2] == "gurobi" and c[0] == "bigm"), None)
            omlt = next((c for c in confs if c[2] == "omlt-highs" and c[0] == "bigm"), None)
            entry = {"model": name, "horizon": H, "best_open_source": "/".join(best) if best else None,
                     "proven": {"/".join(c): sum(ok for _, ok in times[c]) for c in confs},
                     "median_final_gap": {"/".join(c): _median_of(result, name, H, c, "gap") for c in confs},
                     "median_root_gap": {"/".join(c): _median_of(result, name, H, c, "root_gap") for c in confs},
                     "problems": len(next(iter(times.values()))) if times else 0}
            if best and gur:
                solved = {i for i, (_, ok) in enumerate(times[gur]) if ok}
                entry["gurobi_proven"] = len(solved)
                entry["best_open_source_over_gurobi"] = _ratio(times[best], times[gur], solved)
                entry["best_open_source_over_gurobi_cpu"] = _ratio(cpu[best], cpu[gur], solved)
            if omlt:
                every = set(range(len(times[omlt])))
                for s in ("highspy", "highs"):
                    mine = next((c for c in confs if c[2] == s and c[0] == "bigm"), None)
                    if mine:
                        entry[f"nn2mip_{s}_over_omlt_highs"] = _ratio(times[mine], times[omlt], every)
                        entry[f"nn2mip_{s}_over_omlt_highs_cpu"] = _ratio(cpu[mine], cpu[omlt], every)
                if best:
                    entry["best_open_source_over_omlt_highs"] = _ratio(times[best], times[omlt], every)
            out.append(entry)
    return out


def root_gap_ratios(result, base=("bigm", "symbolic", "cbc")) -> list[dict]:
    """Per model, horizon and configuration: the root gap of ``base`` (plain big-M) over the
    configuration's, per problem, as a median. Where no configuration proved the problem's optimum
    the ratio is bracketed: ``(opt - root_base) / (opt - root)`` falls as ``opt`` rises (the
    configuration's root is the higher one), so the best plan found (an upper bound on the
    optimum) gives a lower bound on the ratio and the best proven bound an upper one."""
    out = []
    for name in result["models"]:
        for H in sorted({c["horizon"] for c in result["cells"] if c["model"] == name}):
            cells = {(c["formulation"], c["bounds"], c["solver"]): c for c in result["cells"]
                     if c["model"] == name and c["horizon"] == H}
            if base not in cells:
                continue
            probs = [p for p in result["problems"] if p.get("model") == name and p.get("horizon") == H]
            n = len(cells[base]["rows"])
            optima = [probs[k].get("optimum") if k < len(probs) else None for k in range(n)]
            best_plan = [min((r["objective"] for c in cells.values() if k < len(c["rows"]) for r in [c["rows"][k]]
                              if r.get("objective") is not None and r["status"] in ("optimal", "feasible")),
                             default=None) for k in range(n)]
            best_bound = [max((r["bound"] for c in cells.values() if k < len(c["rows"]) for r in [c["rows"][k]]
                               if r.get("bound") is not None and r["status"] in ("optimal", "feasible")),
                              default=None) for k in range(n)]
            for conf, cell in cells.items():
                exact, low, high, spread = [], [], [], []
                for k in range(n):
                    if k >= len(cell["rows"]):
                        continue
                    rb, rc = cells[base]["rows"][k].get("root"), cell["rows"][k].get("root")
                    sb, sc = cells[base]["rows"][k].get("bigm_spread"), cell["rows"][k].get("bigm_spread")
                    if sb and sc is not None:  # against plain big-M's build of the same problem
                        spread.append(1 - sc / sb)
                    if rb is None or rc is None:
                        continue
                    ratio = lambda opt: (opt - rb) / max(opt - rc, 1e-9)  # noqa: E731
                    if optima[k] is not None:
                        exact.append(ratio(optima[k]))
                    elif best_plan[k] is not None and best_bound[k] is not None:
                        low.append(ratio(best_plan[k]))
                        high.append(ratio(max(best_bound[k], rc + 1e-9)))
                rows = cell["rows"]
                med = lambda v: float(np.median(v)) if v else None  # noqa: E731
                out.append({"model": name, "horizon": H, "config": "/".join(conf),
                            "root_gap_ratio_vs_bigm": med(exact), "problems_with_optimum": len(exact),
                            "ratio_bracket_without_optimum": [med(low), med(high)], "problems_bracketed": len(low),
                            "median_bigm_spread_shrink": med(spread),
                            "median_binaries": med([r["binaries"] for r in rows if r.get("binaries") is not None]),
                            "median_bounds_s": med([r.get("bounds_s", 0.0) for r in rows]),
                            "median_final_gap": med([r["gap"] for r in rows if r.get("gap") is not None])})
    return out


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("mip", "highsbox", "highspy", "gurobipy", "omlt", "pyomo", "torch"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    models = list(result["models"])
    fig, axes = plt.subplots(1, len(models), figsize=(5 * len(models), 3.8), squeeze=False)
    for ax, name in zip(axes[0], models):
        configs = sorted({(c["formulation"], c["bounds"], c["solver"]) for c in result["cells"] if c["model"] == name})
        for conf in configs:
            cs = sorted((c for c in result["cells"] if c["model"] == name
                         and (c["formulation"], c["bounds"], c["solver"]) == conf), key=lambda c: c["horizon"])
            if cs and "proven_within_10s" in cs[0]:
                ax.plot([c["horizon"] for c in cs], [100 * c["proven_within_10s"] for c in cs], "o-",
                        label="/".join(conf))
        ax.set_xlabel("horizon H")
        ax.set_ylabel("% proven optimal within 10 s")
        ax.set_title(f"{name} ({result['models'][name]['relus']} ReLUs)")
        ax.set_ylim(-5, 105)
        ax.legend(fontsize=6)
    save_figure(fig, path)


def plot_references(result: dict, path: Path) -> None:
    """Left: median wall time to optimality per configuration against H (unproven at the cap);
    right: the reference ratios against H (geometric means), with the 1x and 2x lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    cap = result["settings"]["cap"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10.5, 3.8))
    models = list(result["models"])
    styles = ("o-", "s--", "^:", "d-.")  # one line style per model, one colour per configuration
    for j, conf in enumerate(result["configs"]):
        for i, model in enumerate(models):
            cs = sorted((c for c in result["cells"] if c["model"] == model
                         and "/".join((c["formulation"], c["bounds"], c["solver"])) == conf), key=lambda c: c["horizon"])
            if not cs:
                continue
            med = [float(np.median([r["wall_s"] if r["status"] == "optimal" else cap for r in c["rows"]])) for c in cs]
            label = conf.replace('/symbolic', '') + (f" ({model})" if len(models) > 1 else "")
            a.plot([c["horizon"] for c in cs], med, styles[i % len(styles)], color=f"C{j}", label=label)
    a.axhline(cap, color="k", lw=0.6, ls=":")
    a.set_yscale("log")
    a.set_xlabel("horizon H")
    a.set_ylabel(f"median s to optimality (unproven = {cap:g} s cap)")
    a.legend(fontsize=6)
    refs = result.get("references", [])
    for key, label in (("best_open_source_over_gurobi", "best open-source / Gurobi (Gurobi-solved)"),
                       ("nn2mip_highspy_over_omlt_highs", "nn2mip / OMLT, both big-M on highspy"),
                       ("best_open_source_over_omlt_highs", "best open-source / OMLT-HiGHS")):
        for i, model in enumerate(models):
            pts = [(e["horizon"], e[key]) for e in refs
                   if e.get("model", model) == model and e.get(key) and e[key]["geomean"] is not None]
            if not pts:
                continue
            line, = b.plot([h for h, _ in pts], [r["geomean"] for _, r in pts], styles[i % len(styles)],
                           label=label + (f" ({model})" if len(models) > 1 else ""))
            for h, r in pts:  # how many pairs, how many of them censored (a bound, not a time)
                if r["censored"]:
                    b.plot([h], [r["geomean"]], "o", mfc="white", color=line.get_color())
                b.annotate(f"{r['problems']}/{r['censored']}c", (h, r["geomean"]), fontsize=6,
                           textcoords="offset points", xytext=(3, 3))
    for y in (1.0, 2.0):
        b.axhline(y, color="k", lw=0.6, ls=":")
    b.set_yscale("log")
    b.set_xlabel("horizon H")
    b.set_ylabel("time ratio (geomean; open: some censored)")
    b.legend(fontsize=6)
    names = ", ".join(f"{n} ({m['relus']} ReLUs)" for n, m in result["models"].items())
    fig.suptitle(f"{names}: references, {result['settings']['problems']} problems per H, one thread, "
                 f"cap {cap:g} s", fontsize=9)
    save_figure(fig, path)


def plot_root_gaps(paths, path: Path) -> None:
    """Per configuration of runs ``paths`` (e.g. one per horizon): the root-gap ratio against plain
    big-M (a bar; bracketed where no optimum is known: the bracket's ends as a range), and the
    median bound seconds, side by side per horizon."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nn2mip.experiments.common import save_figure

    entries = [e for p in paths for e in json.loads(Path(p).read_text())["root_gap_ratios"]
               if not e["config"].endswith("gurobi")]
    horizons = sorted({e["horizon"] for e in entries})
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 3.8))
    width = 0.8 / max(len(horizons), 1)
    confs = list(dict.fromkeys(e["config"] for e in entries))
    for j, H in enumerate(horizons):
        by = {e["config"]: e for e in entries if e["horizon"] == H}
        xs = np.arange(len(confs)) + (j - (len(horizons) - 1) / 2) * width
        ratio, lo, hi, secs = [], [], [], []
        for c in confs:
            e = by.get(c, {})
            r, br = e.get("root_gap_ratio_vs_bigm"), e.get("ratio_bracket_without_optimum") or [None, None]
            ratio.append(r if r is not None else (br[0] or np.nan))
            lo.append(0.0 if r is not None or br[0] is None else 0.0)
            hi.append(0.0 if r is not None or br[1] is None else max(br[1] - br[0], 0.0))
            secs.append(e.get("median_bounds_s") or 0.0)
        axes[0].bar(xs, ratio, width, yerr=[lo, hi], capsize=2, label=f"H = {H}")
        axes[1].bar(xs, secs, width, label=f"H = {H}")
    for ax in axes:
        ax.set_xticks(np.arange(len(confs)))
        ax.set_xticklabels([c.replace("/cbc", "") for c in confs], rotation=30, ha="right", fontsize=7)
        ax.legend(fontsize=7)
    axes[0].axhline(3.0, color="k", lw=0.6, ls=":")
    axes[0].set_ylabel("big-M root gap / this one (median)")
    axes[1].set_ylabel("median bound-tightening seconds")
    fig.suptitle("push24: root gap against plain big-M, and the seconds the bounds took", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def rescore(args) -> dict:
    """A run's root gaps against optima another run proved on the same problems (e.g. Gurobi
    with a longer cap): the same model and problems are checked by the plain big-M root bound
    both runs record; each problem's optimum becomes the best proven one of either run (two
    proofs must agree within the gap), the rows' root gaps and ``root_gap_ratios`` recomputed."""
    from nn2mip.fileio import atomic_path

    result = json.loads(Path(args.rescore).read_text())
    other = json.loads(Path(args.optima_from).read_text())
    if other["models"] != result["models"]:
        raise SystemExit("--optima-from must be a run of the same models (and epochs)")
    roots = lambda r: {(c["horizon"], k): row.get("root") for c in r["cells"]  # noqa: E731
                       if (c["formulation"], c["bounds"]) == ("bigm", "symbolic") for k, row in enumerate(c["rows"])}
    mine, theirs = roots(result), roots(other)
    for key in set(mine) & set(theirs):
        a, b = mine[key], theirs[key]
        if a is not None and b is not None and abs(a - b) > 1e-6 * max(1.0, abs(a)):
            raise SystemExit(f"--optima-from: the plain big-M root bounds differ at H={key[0]}, problem {key[1]} "
                             f"({a} vs {b}): not the same model and problems")
    proven = {}
    for c in other["cells"]:
        for k, row in enumerate(c["rows"]):
            if row["status"] == "optimal" and row.get("objective") is not None:
                proven.setdefault((c["model"], c["horizon"], k), []).append(row["objective"])
    for p in result["problems"]:
        vals = proven.get((p["model"], p["horizon"], p["problem"]), []) + ([p["optimum"]] if p["optimum"] is not None else [])
        if vals:
            opt = min(vals)
            if any(abs(v - opt) > (args.gap + 1e-6) * max(1.0, abs(opt)) for v in vals):
                p["disagreements"] += 1
            p["optimum"], p["optimum_from"] = opt, args.optima_from
    opts = {(p["model"], p["horizon"], p["problem"]): p["optimum"] for p in result["problems"]}
    for c in result["cells"]:
        for k, row in enumerate(c["rows"]):
            opt = opts.get((c["model"], c["horizon"], k))
            row["root_gap"] = (abs(opt - row["root"]) / max(abs(opt), 1e-9)
                               if opt is not None and row.get("root") is not None else None)
        c.update(cell_summary([r for r in c["rows"] if r["status"] not in ("error", "too_large", "unavailable")]))
    result["root_gap_ratios"] = root_gap_ratios(result)
    result["rescored_with"] = args.optima_from
    if args.output:
        with atomic_path(Path(args.output), force=True) as tmp:
            Path(tmp).write_text(json.dumps(result, indent=1))
    print(json.dumps({"root_gap_ratios": result["root_gap_ratios"],
                      "disagreements": sum(p["disagreements"] for p in result["problems"])}, indent=1))
    return result


def merge(args) -> dict:
    """Runs of one model setting over other horizons (e.g. one run per horizon, each under the
    time a run may take) as one result: cells and problems joined, references recomputed."""
    from nn2mip.fileio import atomic_path

    parts = [json.loads(Path(p).read_text()) for p in args.merge]
    first = parts[0]
    for p in parts[1:]:
        if p["models"] != first["models"] or p["configs"] != first["configs"]:
            raise SystemExit("--merge takes runs of the same models (and epochs) and configurations")
        if p["settings"]["cap"] != first["settings"]["cap"]:
            raise SystemExit("--merge takes runs with the same --cap")
    result = {**first, "runs": [{"file": str(f), "settings": p["settings"], "machine": p["machine"],
                                 "seconds": p.get("seconds")} for f, p in zip(args.merge, parts)],
              "cells": [c for p in parts for c in p["cells"]], "problems": [q for p in parts for q in p["problems"]]}
    result["settings"] = {**first["settings"], "horizons": ",".join(sorted({str(c["horizon"]) for c in result["cells"]},
                                                                            key=int)),
                          "problems": ",".join(str(p["settings"]["problems"]) for p in parts)}
    result["seconds"] = sum(p.get("seconds") or 0 for p in parts)
    result["references"] = references(result, first["settings"]["cap"])
    result["root_gap_ratios"] = root_gap_ratios(result)
    if args.output:
        with atomic_path(Path(args.output), force=True) as tmp:
            Path(tmp).write_text(json.dumps(result, indent=1))
    if args.plot:
        plot_references(result, Path(args.plot))
    print(json.dumps({"disagreements": sum(p["disagreements"] for p in result["problems"]),
                      "bound_violations": sum(p["bound_violations"] for p in result["problems"]),
                      "plan_mismatches": sum(p["plan_mismatches"] for p in result["problems"]),
                      "references": result["references"], "root_gap_ratios": result["root_gap_ratios"]}, indent=1))
    return result


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", help="of push24, push15, cartpole16, sort3 (default: the first three; --quick: push24)")
    ap.add_argument("--horizons", default="1,2,3,5,8")
    ap.add_argument("--problems", type=int, default=20)
    ap.add_argument("--solvers", default="cbc,highs")
    ap.add_argument("--formulations", default="all", help="'all' (every registered formulation) or a list")
    ap.add_argument("--bounds", default="symbolic,lp",
                    help="symbolic (the default passes), lp (LpBounds in every step's passes), step-lp / "
                         "horizon-lp (compile's bound_budget with that bound_scope), step-milp / horizon-milp "
                         "(the same, then MIPs: bound_method='milp')")
    ap.add_argument("--bound-budget", type=float, default=5.0,
                    help="seconds of LP tightening per build for step-lp / horizon-lp (default 5)")
    ap.add_argument("--bound-milp-time", type=float, default=0.5,
                    help="seconds per bound MIP for step-milp / horizon-milp (default 0.5)")
    ap.add_argument("--configs", help="solver:formulation[:bounds] cells (e.g. cbc:bigm,gurobi:bigm,omlt-highs:bigm) "
                    "instead of the product of --solvers, --formulations and --bounds")
    ap.add_argument("--gap", type=float, default=1e-4, help="relative MIP gap of every solve")
    ap.add_argument("--cap", type=float, default=60.0, help="seconds per solve")
    ap.add_argument("--threads", type=int, default=1, help="solver threads (default 1: the machine is shared)")
    ap.add_argument("--transitions", type=int, default=3000)
    ap.add_argument("--train-seconds", type=float, default=20.0)
    ap.add_argument("--train-epochs", type=int, help="train exactly this many epochs (instead of --train-seconds)")
    ap.add_argument("--quick", action="store_true", help="H in {1, 2}, 2 problems, CBC, 5 s cap, a small model "
                                                         "(push24 unless --models names others)")
    ap.add_argument("-o", "--output")
    ap.add_argument("--plot")
    ap.add_argument("--merge", nargs="+", metavar="JSON",
                    help="join the cells of earlier runs (the same model settings, other horizons) into one summary "
                         "with -o / --plot, the references recomputed; nothing is solved")
    ap.add_argument("--plot-root-gaps", nargs="+", metavar="JSON",
                    help="plot the root-gap ratios against plain big-M of earlier runs to --plot; nothing is solved")
    ap.add_argument("--rescore", metavar="JSON", help="recompute this run's root gaps against the optima that "
                    "--optima-from (a run on the same model and problems) proved; nothing is solved; -o writes it")
    ap.add_argument("--optima-from", metavar="JSON")
    args = ap.parse_args(argv)
    if args.rescore:
        if not args.optima_from:
            raise SystemExit("--rescore needs --optima-from")
        return rescore(args)
    if args.plot_root_gaps:
        plot_root_gaps(args.plot_root_gaps, Path(args.plot or "root_gaps.png"))
        return {}
    if args.merge:
        return merge(args)
    if args.quick:
        args.models = args.models or "push24"
        args.horizons, args.problems, args.solvers, args.cap = "1,2", 2, "cbc", 5.0
        args.train_seconds, args.transitions = 3.0, 1000
    args.models = args.models or "push24,push15,cartpole16"
    torch.set_num_threads(1)
    BOUND_BUDGET[0] = args.bound_budget
    BOUND_MILP_TIME[0] = args.bound_milp_time
    t0 = time.perf_counter()
    result = run(args)
    result["seconds"] = round(time.perf_counter() - t0, 1)
    if args.output:
        from nn2mip.fileio import atomic_path

        with atomic_path(Path(args.output), force=True) as tmp:
            Path(tmp).write_text(json.dumps(result, indent=1))
    if args.plot:
        refs = any(c["solver"] in PEERS or c["solver"] == "gurobi" for c in result["cells"])
        (plot_references if refs else plot)(result, Path(args.plot))
    print(json.dumps({"settings": result["settings"], "seconds": result["seconds"],
                      "disagreements": sum(p["disagreements"] for p in result["problems"]),
                      "bound_violations": sum(p["bound_violations"] for p in result["problems"]),
                      "plan_mismatches": sum(p["plan_mismatches"] for p in result["problems"]),
                      "references": result["references"], "root_gap_ratios": result["root_gap_ratios"],
                      "cells": [{k: v for k, v in c.items() if k != "rows"} for c in result["cells"]]}, indent=1))
    return result


if __name__ == "__main__":
    main()
