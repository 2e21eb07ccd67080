"""A plain network emitted once: :class:`NetworkProgram`."""

from __future__ import annotations

import numpy as np

from nn2mip.emit import emit
from nn2mip.errors import ShapeError
from nn2mip.ir import Graph
from nn2mip.program.base import ProgramBase, mip_bound, record_start
from nn2mip.program.solution import Solution, values_of
from nn2mip.solvers import SolveResult, make_model, no_cyclic_gc


class NetworkProgram(ProgramBase):
    """A network emitted once: ``inputs`` and ``outputs`` are object arrays of Var/LinExpr."""

    def __init__(self, graph: Graph, solver: str = "cbc", name: str = "net", formulation="bigm"):
        self._init_base(solver, formulation)
        self.graph = graph
        self.name = name
        self._fixed_inputs = None
        with no_cyclic_gc():
            self._build()
        self._record_counts()

    def _build(self):
        g = self.graph
        self.model = make_model(self.solver, self.name)
        lb, ub = g.input_bounds()
        self.inputs = np.array([self.model.add_var(name=f"in_{i}", lb=mip_bound(lb[i]), ub=mip_bound(ub[i]))
                                for i in range(g.input_size)], dtype=object)
        parts, start = [], 0
        for n in g.inputs:
            s = g.node(n)["size"]
            parts.append(self.inputs[start:start + s])
            start += s
        self.record = self._new_record()
        self.outputs = emit(g, self.model, parts, prefix="", record=self.record)
        self.formulation.extend(self.model, g, self.record, prefix="")
        self._apply_fixed_inputs()  # fix_inputs survives a rebuild (a solve on another backend)

    def fix_inputs(self, x) -> None:
        """Fix the input variables to ``x`` (must lie inside the compiled input bounds)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != self.inputs.shape:
            raise ShapeError(f"the network takes {self.inputs.size} inputs, got {x.size}")
        lb, ub = self.graph.input_bounds()
        if np.any(x < lb) or np.any(x > ub):
            i = int(np.argmax((x < lb) | (x > ub)))
            raise ShapeError(f"input {i} = {x[i]} lies outside the compiled bounds [{lb[i]}, {ub[i]}]: "
                             "the big-M constants would be unsound; recompile with wider input_bounds")
        self._fixed_inputs = x
        self._apply_fixed_inputs()

    def _apply_fixed_inputs(self):
        for v, val in zip(self.inputs, self._fixed_inputs if self._fixed_inputs is not None else ()):
            self._fix(v, val)

    def _emit_records(self) -> list:
        return [self.record]

    def _start(self, warm_start):
        x = np.asarray(warm_start, dtype=float).reshape(-1)
        if x.size != self.inputs.size:
            raise ShapeError(f"warm_start for a network needs {self.inputs.size} input values, got {x.size}")
        pairs = {v.idx: (v, float(val)) for v, val in zip(self.inputs, x)}
        record_start(self.graph, self.record, x, pairs)
        return list(pairs.values())

    def _solution(self, res: SolveResult) -> Solution:
        sol = self._common(res)
        sol.inputs = values_of(self.inputs, res.x)
        sol.outputs = values_of(self.outputs, res.x)
        sol.objective_exact = sol.objective
        return sol
