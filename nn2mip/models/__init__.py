"""nn2mip's model classes, registered by name so checkpoints can rebuild them safely.

A checkpoint stores a class *name* from this registry, a config of plain values and a
state dict: loading never imports or unpickles arbitrary code. A model class provides
``config() -> dict`` (JSON-able) and accepts ``cls(**config)``. Plugins may add classes
through the entry-point group ``nn2mip.models`` (:mod:`nn2mip.registry`); a lookup imports
the built-in model modules first (:mod:`nn2mip.models.all`).
"""

from nn2mip.registry import models as registry


def register_model(cls):
    """Class decorator: make ``cls`` loadable from nn2mip checkpoints under its name."""
    registry.register(cls.__name__, cls, origin=f"{cls.__module__}.{cls.__qualname__}")
    return cls


__all__ = ["registry", "register_model"]
