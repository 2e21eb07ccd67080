"""IR -> IR passes, one file each. Import as ``nn2mip.passes`` (never the bare ``passes``).

``default_passes()`` is the pipeline ``nn2mip.lower`` runs (to a fixpoint):
dead-unit elimination, identity folding (with affine chain merging), sound interval
bounds, stable ReLU removal, symbolic (DeepPoly/CROWN linear-relaxation) bounds.
``bound_passes()`` are the interval-only bounds passes for re-tightening a graph whose
input bounds changed (before symbolic bounds through time, ``nn2mip.compile``'s per-step
default; :class:`nn2mip.program.Program` now runs interval + symbolic + stable ReLU per
step, with the window's states as linear forms of the plan's actions).
Opt-in: :class:`LpBounds` (two LPs per unstable ReLU) and :class:`DataBounds`
(UNSOUND bounds from a dataset, recorded in ``graph.meta["unsound_bounds"]``).
"""

from nn2mip.passes.data_bounds import DataBounds
from nn2mip.passes.drop_zero import DropZero
from nn2mip.passes.fold_identity import FoldIdentity
from nn2mip.passes.interval_bounds import IntervalBounds
from nn2mip.passes.lp_bounds import LpBounds
from nn2mip.passes.stable_relu import StableRelu
from nn2mip.passes.symbolic_bounds import SymbolicBounds
from nn2mip.registry import passes as registry

for _p in (DropZero, FoldIdentity, IntervalBounds, SymbolicBounds, StableRelu, LpBounds, DataBounds):
    registry.register(_p.name, _p)


def default_passes() -> list:
    """The default pipeline, run to a fixpoint by the pass manager."""
    return [DropZero(), FoldIdentity(), IntervalBounds(), StableRelu(), SymbolicBounds()]


def bound_passes(reset: bool = True) -> list:
    """Bounds-only passes for re-tightening a graph whose input bounds changed."""
    return [IntervalBounds(reset=reset), StableRelu()]


__all__ = ["DropZero", "FoldIdentity", "IntervalBounds", "SymbolicBounds", "StableRelu", "LpBounds", "DataBounds",
           "default_passes", "bound_passes", "registry"]
