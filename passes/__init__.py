"""IR -> IR passes, one file each. Import as ``nn2mip.passes`` (never the bare ``passes``).

``default_passes()`` is the pipeline ``nn2mip.lower`` runs (to a fixpoint):
dead-unit elimination, identity folding (with affine chain merging), sound interval
bounds, stable ReLU removal, symbolic (DeepPoly/CROWN linear-relaxation) bounds, dominated
max-pooling elements dropped.
``step_passes()`` is the per-step pipeline ``nn2mip.compile`` runs on every horizon step's
graph copy once the window's bounds are set: interval bounds reset to the window, symbolic
bounds (the window's states as linear forms of the plan's actions), stable ReLU removal;
``step_passes(symbolic=False)`` is the interval-only one.
Opt-in: :class:`LpBounds` (two LPs per unstable ReLU) and :class:`DataBounds`
(UNSOUND bounds from a dataset, recorded in ``graph.meta["unsound_bounds"]``).
"""

from nn2mip.passes.data_bounds import DataBounds
from nn2mip.passes.dominated_max import DominatedMax
from nn2mip.passes.drop_zero import DropZero
from nn2mip.passes.fold_identity import FoldIdentity
from nn2mip.passes.interval_bounds import IntervalBounds
from nn2mip.passes.lp_bounds import LpBounds
from nn2mip.passes.stable_relu import StableRelu
from nn2mip.passes.symbolic_bounds import SymbolicBounds
from nn2mip.pipeline import DEFAULT, build_pipeline
from nn2mip.registry import passes as registry

for _p in (DropZero, FoldIdentity, IntervalBounds, SymbolicBounds, StableRelu, LpBounds, DataBounds, DominatedMax):
    registry.register(_p.name, _p)


def default_passes() -> list:
    """The default pipeline (:data:`nn2mip.pipeline.DEFAULT_PIPELINE`), run to a fixpoint by the
    pass manager: drop zero units, fold identities, interval bounds, stable ReLUs, symbolic bounds."""
    return build_pipeline(DEFAULT)


def step_passes(symbolic: bool = True) -> list:
    """The per-step pipeline (``nn2mip.compile(..., step_passes=)``): passes that only tighten
    bounds or relabel provably stable units, re-run on each step's graph copy once its window
    bounds are set. ``symbolic=False``: interval bounds and stable ReLU removal only."""
    if not symbolic:
        return [IntervalBounds(reset=True), StableRelu()]
    return [IntervalBounds(reset=True), SymbolicBounds(), StableRelu()]


__all__ = ["DropZero", "FoldIdentity", "IntervalBounds", "SymbolicBounds", "StableRelu", "LpBounds", "DataBounds",
           "default_passes", "step_passes", "registry", "DominatedMax"]
