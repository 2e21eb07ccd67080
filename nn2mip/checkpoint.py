"""nn2mip checkpoints and model files.

A checkpoint is a ``torch.save``'d dict of plain data (loadable with
``torch.load(..., weights_only=True)``)::

    {"format": "nn2mip-checkpoint", "version": 1,
     "class": "DynamicsMLP", "config": {...}, "state_dict": {...}, "meta": {...}}

``meta`` carries what the planners and the compiler need: state/action dims, history,
normalisation, data ranges, training metrics. ``load_model`` also opens
``torch.export.save`` programs (``.pt2``).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import torch

from nn2mip.errors import ModelFileError
from nn2mip.fileio import atomic_path

FORMAT = "nn2mip-checkpoint"
VERSION = 1


def save_checkpoint(path, model, meta: dict | None = None, force: bool = False) -> Path:
    """Write ``model`` (an instance of a registered nn2mip model class) atomically."""
    from nn2mip.models import registry

    cls_name = type(model).__name__
    if cls_name not in registry or registry.get(cls_name) is not type(model):
        raise ModelFileError(f"{cls_name} is not a registered nn2mip model class; decorate it with "
                             "nn2mip.models.register_model, or save it with torch.export.save instead")
    payload = {"format": FORMAT, "version": VERSION, "class": cls_name, "config": model.config(),
               "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
               "meta": dict(meta or {})}
    with atomic_path(path, force=force) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_checkpoint(path):
    """Load an nn2mip checkpoint: ``(model in eval mode, meta)``."""
    from nn2mip.models import registry

    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"{path}: no such file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ModelFileError(f"{path} is not an nn2mip checkpoint that loads safely (weights_only=True): "
                             f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelFileError(f"{path} is a torch file but not an nn2mip checkpoint (no 'format': {FORMAT!r}); "
                             "save models with nn2mip.checkpoint.save_checkpoint or torch.export.save")
    if payload.get("version", 0) > VERSION:
        raise ModelFileError(f"{path} has checkpoint version {payload['version']}; this nn2mip reads up to "
                             f"{VERSION}: upgrade nn2mip")
    # importing the model modules registers their classes
    import nn2mip.models.all  # noqa: F401

    cls = registry.get(payload["class"])
    model = cls(**payload["config"])
    model.load_state_dict(payload["state_dict"])
    model.eval()
    return model, payload.get("meta", {})


def load_model(path):
    """Load a model file: ``(model, meta)`` for a checkpoint or a ``torch.export`` program (.pt2)."""
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"{path}: no such file")
    if path.suffix == ".pt2":
        try:
            return torch.export.load(str(path)), {}
        except Exception as exc:
            raise ModelFileError(f"{path} is not a torch.export program (torch.export.save): {exc}") from exc
    if not zipfile.is_zipfile(path):
        raise ModelFileError(f"{path} is not a model file: expected an nn2mip checkpoint (.pt) or a "
                             "torch.export program (.pt2)")
    return load_checkpoint(path)
