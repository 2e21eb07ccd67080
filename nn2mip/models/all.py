"""Import every built-in model module so its classes register (used when loading checkpoints)."""

import importlib

for _mod in ("nn2mip.models.mlp", "nn2mip.sparsify.modules", "nn2mip.models.gnn",
             "nn2mip.models.ensemble"):
    try:
        importlib.import_module(_mod)
    except ModuleNotFoundError as exc:  # a module not written yet; any other error is real
        if exc.name != _mod:
            raise
