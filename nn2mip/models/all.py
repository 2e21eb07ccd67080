"""Import every built-in model module so its classes register (used when loading checkpoints).

By name, so that a model module may import this one (``MeanEnsemble`` rebuilds its members
from their class names) without an import cycle.
"""

import importlib

for _mod in ("nn2mip.models.mlp", "nn2mip.sparsify.modules", "nn2mip.models.gnn", "nn2mip.models.ensemble"):
    importlib.import_module(_mod)
