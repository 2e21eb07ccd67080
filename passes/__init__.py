"""IR -> IR passes, one file each. Import as ``nn2mip.passes`` (never the bare ``passes``).

``default_passes()`` is the pipeline ``nn2mip.lower`` runs; ``bound_passes()`` are the
bounds-only passes ``nn2mip.compile`` re-runs per horizon step once bounds through time
are known.
"""

from nn2mip.passes.interval_bounds import IntervalBounds
from nn2mip.passes.stable_relu import StableRelu
from nn2mip.registry import passes as registry

for _p in (IntervalBounds, StableRelu):
    registry.register(_p.name, _p)


def default_passes() -> list:
    """The default pipeline, run to a fixpoint by the pass manager."""
    return [IntervalBounds(), StableRelu()]


def bound_passes(reset: bool = True) -> list:
    """Bounds-only passes for re-tightening a graph whose input bounds changed."""
    return [IntervalBounds(reset=reset), StableRelu()]


__all__ = ["IntervalBounds", "StableRelu", "default_passes", "bound_passes", "registry"]
