"""Frontends: torch models -> :class:`nn2mip.ir.Graph`. Import as ``nn2mip.frontends``.

A frontend is a module or object with ``name``, ``accepts(model) -> bool`` and
``lower(model, **options) -> Graph``. Built-ins are registered here in priority order;
third-party ones come through the entry-point group ``nn2mip.frontends``.
"""

from nn2mip.frontends import nn2mip_module, torch_sequential
from nn2mip.registry import frontends as registry

for _fe in (nn2mip_module, torch_sequential):
    registry.register(_fe.name, _fe)

__all__ = ["registry", "nn2mip_module", "torch_sequential"]
