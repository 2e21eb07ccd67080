"""Frontends: torch models -> :class:`nn2mip.ir.Graph`. Import as ``nn2mip.frontends``.

A frontend is a module or object with ``name``, ``accepts(model) -> bool`` and
``lower(model, **options) -> Graph``. All lowering lives here: nn2mip's model classes
(:mod:`nn2mip.models`, torch modules only) are lowered by :mod:`.dynamics_mlp`,
:mod:`.ensemble` and :mod:`.gnn`. Built-ins are registered here in priority order
(``nn2mip.lower`` picks the first that accepts a model); third-party ones come through
the entry-point group ``nn2mip.frontends`` and are tried after the built-ins.
"""

from nn2mip.frontends import dynamics_mlp, ensemble, gnn, nn2mip_module, torch_export, torch_sequential
from nn2mip.registry import frontends as registry

# nn2mip's own model classes first, then the protocol for self-lowering objects, then torch
for _fe in (dynamics_mlp, ensemble, gnn, nn2mip_module, torch_sequential, torch_export):
    registry.register(_fe.name, _fe)

__all__ = ["registry", "dynamics_mlp", "ensemble", "gnn", "nn2mip_module", "torch_sequential", "torch_export"]
