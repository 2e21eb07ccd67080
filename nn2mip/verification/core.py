"""Local robustness of a classifier as MIPs: :func:`verify`, :func:`certify`, :class:`Nn2mipMargins`.

For an input ``x`` with label ``y`` (the predicted class unless given) the question is the
minimum margin over the ball ``B = {x' : |x' - x|_inf <= eps} ∩ [clip_lo, clip_hi]``::

    m*(x) = min_{x' in B} logit_y(x') - max_{k != y} logit_k(x')   (or - logit_t with a target t)
          = min_{k != y} min_{x' in B} logit_y(x') - logit_k(x')

The second line is what is solved: one MIP per other class on one compiled network whose input
bounds are the ball. Why one per class and not one MIP with a max encoding: each per-class MIP
is the network's MIP with a linear objective, so it needs no big-M constant for the max (whose
constants would come from the output bounds, loose exactly where the classes are close), every
answer is a proven bound from a standard solve, and the search stops at the first class whose
incumbent is a counterexample (the classes are tried runner-up first). The cost is up to
``classes - 1`` solves of the same model; the rows are built once.

Certificates (:class:`Certificate`): ``verified`` when every class's proven lower bound is
above ``tol`` (bounds that a solver did not prove never count: ``Solution.bound_source``);
``counterexample`` when an incumbent has a negative margin *and* the model's own runtime
(onnxruntime, torch: :mod:`.forward`) agrees on the point; ``unknown`` otherwise (the time
limit ran out first, or the MIP's point does not reproduce).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from nn2mip.errors import Nn2mipError, ShapeError
from nn2mip.verification.forward import ReferenceForward, margin

VERIFIED, COUNTEREXAMPLE, UNKNOWN = "verified", "counterexample", "unknown"
NORMS = ("linf",)


class VerificationError(Nn2mipError, ValueError):
    """A verification query that cannot be asked: a bad epsilon, norm, label, target or clip range."""


@dataclass
class MarginSolve:
    """One class's MIP: ``min logit_label - logit_other`` over the ball.

    ``value`` is the incumbent's margin (NaN without one), ``bound`` a proven lower bound of
    the minimum (NaN when none was proven), ``x`` the incumbent's input.
    """

    other: int
    status: str
    value: float = math.nan
    bound: float = math.nan
    bound_source: str = ""
    seconds: float = 0.0
    x: np.ndarray | None = None


@dataclass
class Certificate:
    """The answer for one input; margins are of ``label`` against the other classes (or ``target``).

    ``margin_lower``: the proven lower bound of the minimum margin over the ball (NaN when not
    every class got a proven bound); ``margin_upper``: the smallest margin the MIPs' incumbents
    reached (an upper bound of the minimum); equal within the gap when ``exact``.
    ``counterexample``: the input (in the model's sample shape) with ``counterexample_margin``,
    the margin the model's own runtime computes there (< 0).
    """

    index: int
    status: str
    label: int
    predicted: int
    target: int | None
    epsilon: float
    margin_at_input: float
    margin_lower: float = math.nan
    margin_upper: float = math.nan
    exact: bool = False
    build_seconds: float = 0.0
    solve_seconds: float = 0.0
    classes: list = field(default_factory=list)
    counterexample: np.ndarray | None = None
    counterexample_margin: float = math.nan
    runtime: str = ""
    note: str = ""

    def to_dict(self) -> dict:
        """Plain data for JSON (the counterexample itself is saved as .npy, not here)."""
        keys = ("index", "status", "label", "predicted", "target", "epsilon", "margin_at_input", "margin_lower",
                "margin_upper", "exact", "build_seconds", "solve_seconds", "counterexample_margin", "runtime", "note")
        out = {k: getattr(self, k) for k in keys}
        out["classes"] = [{"other": c.other, "status": c.status, "value": c.value, "bound": c.bound,
                           "bound_source": c.bound_source, "seconds": c.seconds} for c in self.classes]
        return out


@dataclass
class VerificationResult:
    """All inputs' :class:`Certificate` s and the query they answer."""

    certificates: list
    epsilon: float
    norm: str
    time_limit: float | None
    solver: str
    clip: tuple | None = None

    @property
    def counts(self) -> dict:
        """``{"verified": n, "counterexample": n, "unknown": n}``."""
        out = {VERIFIED: 0, COUNTEREXAMPLE: 0, UNKNOWN: 0}
        for c in self.certificates:
            out[c.status] += 1
        return out

    def summary(self) -> dict:
        """The JSON summary: the query, the counts and every certificate."""
        return {"epsilon": self.epsilon, "norm": self.norm, "time_limit": self.time_limit, "solver": self.solver,
                "clip": None if self.clip is None else list(self.clip), "counts": self.counts,
                "build_seconds": sum(c.build_seconds for c in self.certificates),
                "solve_seconds": sum(c.solve_seconds for c in self.certificates),
                "inputs": [c.to_dict() for c in self.certificates]}

    def table(self) -> str:
        """One line per input: status, label, the proven bound and the best incumbent of the margin."""
        def f(v):
            return "-" if v is None or not math.isfinite(v) else f"{v:.4g}"

        rows = [("input", "status", "label", "pred", "margin@x", "lower", "upper", "build s", "solve s")]
        for c in self.certificates:
            rows.append((str(c.index), c.status + ("" if not c.note else " *"), str(c.label), str(c.predicted),
                         f(c.margin_at_input), f(c.margin_lower), f(c.margin_upper), f"{c.build_seconds:.2f}",
                         f"{c.solve_seconds:.2f}"))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in rows]
        n = self.counts
        lines.append(f"eps {self.epsilon:g} ({self.norm}): {n[VERIFIED]} verified, {n[COUNTEREXAMPLE]} "
                     f"counterexample, {n[UNKNOWN]} unknown of {len(self.certificates)}")
        notes = [f"  * input {c.index}: {c.note}" for c in self.certificates if c.note]
        return "\n".join(lines + notes)


class Nn2mipMargins:
    """The ball's MIP compiled by nn2mip once; :meth:`solve` minimises one class difference.

    ``model`` is anything :func:`nn2mip.compile` takes (an IR Graph lowered once is cheapest
    for many inputs); ``build_seconds`` is the time :func:`nn2mip.compile` took.
    """

    def __init__(self, model, lo, hi, *, solver: str = "cbc", passes="default", formulation="bigm",
                 frontend: str | None = None):
        import nn2mip

        t0 = time.perf_counter()
        kw = {} if frontend is None else {"frontend": frontend}
        self.prog = nn2mip.compile(model, input_bounds=(lo, hi), solver=solver, passes=passes,
                                   formulation=formulation, **kw)
        self.build_seconds = time.perf_counter() - t0
        self.solver = solver

    def _quiet(self):
        """CBC prints CLP's log of an infeasible or a warm-started LP on stdout even when quiet: it
        would interleave with the command's table."""
        import contextlib

        return _quiet_c_stdout() if self.prog.solver == "cbc" else contextlib.nullcontext()

    def solve(self, label: int, other: int, time_limit: float | None, start=None, cutoff=None) -> MarginSolve:
        """Minimise ``logit_label - logit_other``; with ``cutoff`` only over the points whose
        difference is at most ``cutoff`` (a row), so an infeasible MIP proves it above."""
        import mip

        out = self.prog.outputs
        expr = out[label] - out[other]
        if not isinstance(expr, (mip.LinExpr, mip.Var)):  # both logits constant over the ball
            return MarginSolve(other, "optimal", float(expr), float(expr), "constant")
        model = self.prog.model
        model.objective = mip.minimize(expr)
        row = None if cutoff is None else model.add_constr(expr <= float(cutoff), name="margin_cutoff")
        try:
            with self._quiet():
                sol = self.prog.solve(time_limit=time_limit, warm_start=start)
        finally:
            if row is not None:
                model.remove(row)
        if sol.status == "infeasible" and row is not None:
            return MarginSolve(other, "infeasible", math.nan, float(cutoff), "infeasible", sol.seconds)
        bound = sol.best_bound if sol.bound_source else math.nan
        x = sol.inputs if sol.ok else None
        return MarginSolve(other, sol.status, sol.objective if sol.ok else math.nan, bound, sol.bound_source,
                           sol.seconds, x)


@contextlib.contextmanager
def _quiet_c_stdout():
    """File descriptor 1 points at /dev/null meanwhile (what C libraries print to), whatever
    ``sys.stdout`` is (a terminal, a pipe, a test's capture)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def ball(x, epsilon: float, clip=None):
    """``(lo, hi)`` of the l-inf ball around ``x`` intersected with ``clip = (lo, hi)``."""
    lo, hi = x - epsilon, x + epsilon
    if clip is not None:
        lo, hi = np.maximum(lo, clip[0]), np.minimum(hi, clip[1])
    return lo, hi


def certify(margins, forward: ReferenceForward, x, lo, hi, *, index: int = 0, epsilon: float = math.nan,
            label: int | None = None, target: int | None = None, time_limit: float | None = 60.0,
            tol: float = 1e-6, complete: bool = False, sample_shape=None, warm_start: bool = True,
            decide: bool = False) -> Certificate:
    """Decide one input: the per-class MIPs of ``margins`` (an object with ``solve(label, other,
    time_limit, start) -> MarginSolve`` and ``build_seconds``), runner-up class first, within
    ``time_limit`` seconds of solving in all; a negative incumbent is re-checked with ``forward``.

    Without ``complete`` the search stops at the first reproduced counterexample (the status is
    decided; ``margin_lower`` is then NaN). ``warm_start`` hands the clean input ``x`` (which
    lies in the ball) to each solve as its first incumbent. ``decide`` asks each MIP only about
    the points whose margin is at most ``tol`` (a row; ``margins.solve(..., cutoff=tol)``): an
    infeasible MIP proves that class above ``tol`` without closing the gap to the exact minimum,
    and a feasible one still finds the minimum, so statuses are decided sooner; ``margin_lower``
    is then ``tol`` for the classes proven that way.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    logits = forward.logits(x)
    predicted = int(np.argmax(logits))
    n_classes = logits.size
    label = predicted if label is None else int(label)
    for what, k in (("label", label), ("target", target)):
        if k is not None and not 0 <= k < n_classes:
            raise VerificationError(f"{what} {k} is not a class of this model (it has {n_classes} outputs: "
                                    f"0..{n_classes - 1})")
    if target is not None and target == label:
        raise VerificationError(f"target {target} is the label itself; give another class")
    cert = Certificate(index, UNKNOWN, label, predicted, target, float(epsilon), margin(logits, label, target),
                       build_seconds=float(getattr(margins, "build_seconds", 0.0)), runtime=forward.runtime)
    others = [target] if target is not None else [k for k in np.argsort(-logits) if k != label]
    deadline = None if time_limit is None else time.perf_counter() + float(time_limit)
    shape = sample_shape or x.shape
    for k in others:
        remaining = None if deadline is None else deadline - time.perf_counter()
        if remaining is not None and remaining <= 0.01:
            cert.classes.append(MarginSolve(int(k), "not_solved"))
            cert.note = "the time limit ran out before every class was solved"
            continue
        kw = {"cutoff": tol} if decide else {}
        s = margins.solve(label, int(k), remaining, start=x if warm_start else None, **kw)
        cert.solve_seconds += s.seconds
        cert.classes.append(s)
        if math.isfinite(s.value) and s.value < 0 and s.x is not None:
            x_adv = np.clip(np.asarray(s.x, dtype=np.float64).reshape(-1), lo, hi)  # solver tolerances aside
            m_ref = margin(forward.logits(x_adv), label, target)
            if m_ref < 0:
                cert.status = COUNTEREXAMPLE
                cert.counterexample = x_adv.reshape(shape)
                cert.counterexample_margin = m_ref
                if not complete:
                    break
            else:
                cert.note = (f"the MIP's point for class {k} (margin {s.value:.3g}) has margin {m_ref:.3g} in "
                             f"{forward.runtime}: not counted")
    values = [c.value for c in cert.classes if math.isfinite(c.value)]
    cert.margin_upper = min(values) if values else math.nan
    bounds = [c.bound for c in cert.classes]
    cert.margin_lower = min(bounds) if bounds and all(math.isfinite(b) for b in bounds) and \
        len(cert.classes) == len(others) else math.nan
    cert.exact = bool(cert.classes) and len(cert.classes) == len(others) and \
        all(c.status in ("optimal",) or c.bound_source == "constant" for c in cert.classes)
    proven = all(c.bound > tol or c.bound_source == "infeasible" for c in cert.classes)
    if cert.status != COUNTEREXAMPLE and math.isfinite(cert.margin_lower) and proven:
        cert.status = VERIFIED
    if decide:
        cert.exact = False  # classes proven infeasible above tol have no exact minimum
    return cert


def split_inputs(x, input_size: int, sample_shape=None):
    """``x`` as ``(batch, input_size)`` and the shape of one sample: one input (``input_size``
    entries in any shape) or a batch (first axis) of them; ShapeError otherwise."""
    arr = np.asarray(x)
    if arr.dtype == object or not np.issubdtype(arr.dtype, np.number):
        raise ShapeError(f"the inputs must be an array of numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if arr.ndim >= 2 and int(np.prod(arr.shape[1:])) == input_size:
        batch, shape = arr.reshape(arr.shape[0], input_size), arr.shape[1:]
    elif arr.size == input_size:
        batch, shape = arr.reshape(1, input_size), arr.shape
    else:
        raise ShapeError(f"the inputs have shape {arr.shape}, but the model takes {input_size} numbers: give one "
                         f"input ({input_size} entries) or a batch of shape (N, {input_size}) or (N, *input shape)")
    if batch.shape[0] == 0:
        raise ShapeError("the inputs are an empty batch")
    bad = ~np.isfinite(batch)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise ShapeError(f"input {i} has a non-finite entry {batch[i, j]} at position {j}; give finite numbers")
    return batch, tuple(sample_shape) if sample_shape else tuple(shape)


def _check_query(epsilon, norm, clip):
    if norm not in NORMS:
        raise VerificationError(f"norm {norm!r} is not supported: only 'linf' (the l-inf ball is a box, so the "
                                "MIP stays linear with no extra rows)")
    if isinstance(epsilon, (bool, str, bytes)):
        raise VerificationError(f"epsilon must be a number, got {epsilon!r}")
    try:
        epsilon = float(epsilon)
    except (TypeError, ValueError):
        raise VerificationError(f"epsilon must be a number, got {epsilon!r}") from None
    if not (math.isfinite(epsilon) and epsilon > 0):
        raise VerificationError(f"epsilon={epsilon!r} must be a finite number > 0 (the radius of the ball)")
    if clip is not None:
        try:
            c_lo, c_hi = (float(v) for v in clip)
        except (TypeError, ValueError):
            raise VerificationError(f"clip must be a pair (lo, hi) of numbers, got {clip!r}") from None
        if math.isnan(c_lo) or math.isnan(c_hi) or c_lo >= c_hi:
            raise VerificationError(f"clip=({c_lo}, {c_hi}) is not a range: give lo < hi")
        clip = (c_lo, c_hi)
    return epsilon, clip


def verify(model, x, epsilon, norm: str = "linf", *, label=None, target: int | None = None, clip=None,
           time_limit: float | None = 60.0, solver: str = "cbc", passes="default", formulation="bigm",
           tol: float = 1e-6, complete: bool = False, warm_start: bool = False, decide: bool = False,
           progress=None) -> VerificationResult:
    """Certify ``model``'s prediction on each input of ``x`` over the l-inf ``epsilon``-ball.

    Args:
        model: an ONNX model (path or ``onnx.ModelProto``), a torch module, a ``torch.export``
            program, or a path nn2mip can load (:func:`nn2mip.checkpoint.load_model`). The
            model's one output is the logits.
        x: one input or a batch (first axis) of them, flat or in the model's input shape.
        epsilon: the radius (> 0) of the ball; ``norm``: ``"linf"`` only.
        label: the class to certify (an int, or one per input); default the predicted one.
        target: minimise ``logit_label - logit_target`` only, instead of against every class.
        clip: ``(lo, hi)``, the valid input range the ball is intersected with (e.g. ``(0, 1)``
            for pixels); the inputs must lie in it.
        time_limit: seconds of solving per input (all its classes together), None for none.
        solver: ``"cbc"`` or ``"highs"`` (``"gurobi"`` where installed).
        passes, formulation: as :func:`nn2mip.compile`.
        tol: a proven lower bound must exceed this for ``verified`` (the solver's
            feasibility tolerances make margins within it meaningless).
        complete: solve every class even after a counterexample (exact minimum margins).
        warm_start: give each solve the clean input as its first incumbent (off by default:
            CBC re-solves the start's LP and prints CLP's log on stdout, and it never
            decides a status: the clean input is no counterexample).
        decide: settle each status sooner instead of computing the exact minimum margin: every
            MIP gets the row ``margin <= tol``, so its infeasibility proves the class (the
            reported lower bound is then ``tol``), see :func:`certify`.
        progress: ``progress(certificate)`` called after each input.

    Returns a :class:`VerificationResult`; see the module docstring for the statuses.
    """
    epsilon, clip = _check_query(epsilon, norm, clip)
    from nn2mip.solvers import check_limits, solver_info

    check_limits(time_limit, None)
    solver_info(solver)
    if isinstance(model, (str, bytes)) or hasattr(model, "__fspath__"):
        from nn2mip.checkpoint import load_model

        model, _meta = load_model(model)
    from nn2mip.lowering import lower

    graph = lower(model, input_bounds=None, passes=[])  # once: each input's compile starts from a copy
    if len(graph.inputs) != 1 or len(graph.outputs) != 1:
        raise ShapeError(f"verification needs a model with one input and one output (the logits); this one has "
                         f"{len(graph.inputs)} inputs and {len(graph.outputs)} outputs")
    shapes = graph.meta.get("input_shapes") or {}
    model_shape = shapes.get(graph.inputs[0])
    batch, sample_shape = split_inputs(x, graph.input_size)
    ref_shape = tuple(model_shape[1:]) if model_shape and len(model_shape) > 1 else sample_shape
    forward = ReferenceForward(model, sample_shape=ref_shape)
    if label is not None and not np.issubdtype(np.asarray(label).dtype, np.integer):
        raise VerificationError(f"label must be a class index (an integer), got {label!r}")
    if label is not None and np.asarray(label).size not in (1, len(batch)):
        raise VerificationError(f"{np.asarray(label).size} labels for {len(batch)} inputs: give one label for all "
                                "or one per input")
    labels = [None] * len(batch) if label is None else np.resize(np.asarray(label).reshape(-1), len(batch))
    if clip is not None:
        out = (batch < clip[0]) | (batch > clip[1])
        if out.any():
            i, j = (int(v) for v in np.argwhere(out)[0])
            raise VerificationError(f"input {i} has entry {j} = {batch[i, j]:g} outside the clip range "
                                    f"[{clip[0]:g}, {clip[1]:g}]; widen the range or fix the input")
    certs = []
    for i, xi in enumerate(batch):
        lo, hi = ball(xi, epsilon, clip)
        margins = Nn2mipMargins(graph, lo, hi, solver=solver, passes=passes, formulation=formulation)
        cert = certify(margins, forward, xi, lo, hi, index=i, epsilon=epsilon,
                       label=None if labels[i] is None else int(labels[i]), target=target, time_limit=time_limit,
                       tol=tol, complete=complete, sample_shape=sample_shape, warm_start=warm_start, decide=decide)
        certs.append(cert)
        if progress is not None:
            progress(cert)
    return VerificationResult(certs, epsilon, norm, time_limit, solver, clip)
