"""Frontends: torch models -> :class:`nn2mip.ir.Graph`. Import as ``nn2mip.frontends``.

A frontend is a module or object with ``name``, ``accepts(model) -> bool`` and
``lower(model, **options) -> Graph``. Built-ins are registered here in priority order
(``nn2mip.lower`` picks the first that accepts a model); third-party ones come through
the entry-point group ``nn2mip.frontends`` and are tried after the built-ins.
"""

from nn2mip.frontends import gnn, nn2mip_module, torch_export, torch_sequential
from nn2mip.registry import frontends as registry

# gnn before nn2mip_module: an InteractionGNN also has nn2mip_lower
for _fe in (gnn, nn2mip_module, torch_sequential, torch_export):
    registry.register(_fe.name, _fe)

__all__ = ["registry", "gnn", "nn2mip_module", "torch_sequential", "torch_export"]
