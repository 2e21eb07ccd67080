"""nn2mip checkpoints and model files.

A checkpoint is a ``torch.save``'d dict of plain data (loadable with
``torch.load(..., weights_only=True)``)::

    {"format": "nn2mip-checkpoint", "version": 1,
     "class": "DynamicsMLP", "config": {...}, "state_dict": {...}, "meta": {...}}

``meta`` carries what the planners and the compiler need: state/action dims, history,
normalisation, data ranges, training metrics. ``load_model`` also opens
``torch.export.save`` programs (``.pt2``), recognised by their content, and ONNX models
(``.onnx``: protobuf data, read with ``onnx.load`` and checked with ``onnx.checker``).

Loading never unpickles arbitrary objects: checkpoints go through
``torch.load(weights_only=True)``; ``torch.export.load`` itself would unpickle with
``weights_only=False`` (tensor subclasses, custom objects, sample inputs), so nn2mip
loads ``.pt2`` files with ``torch.load`` forced to ``weights_only=True`` and plain
``pickle`` loading refused (:func:`safe_export_load`).
"""

from __future__ import annotations

import contextlib
import io
import pickle
import re
import threading
import zipfile
from pathlib import Path

import torch

from nn2mip.errors import ModelFileError, Nn2mipError
from nn2mip.fileio import atomic_path

FORMAT = "nn2mip-checkpoint"
VERSION = 1


def save_checkpoint(path, model, meta: dict | None = None, force: bool = False) -> Path:
    """Write ``model`` (an instance of a registered nn2mip model class) atomically.

    Raises ModelFileError for an unregistered class; FileExistsError (without ``force``)
    if ``path`` exists.
    """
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


_ADVICE = re.compile(r"[^.]*(weights_only\W*(set to\W*|=\W*)?False|In PyTorch 2\.6|trusted source|documentation of "
                     r"torch\.load)[^.]*\.\s*", re.IGNORECASE)


def _first_line(exc: BaseException) -> str:
    """The informative line of an exception: torch's weights_only refusal names the global it
    refused; its advice to reload with ``weights_only=False`` (unsafe) is dropped."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    for ln in lines:
        if "unsupported global" in ln.lower() or "Unsupported operand" in ln:
            # torch goes on to suggest allowlisting the global "if you trust" it: not our advice
            return f"{type(exc).__name__}: {ln.split('. Please use', 1)[0].rstrip('.')}"
    kept = [t for t in (_ADVICE.sub("", ln).strip() for ln in lines) if t]
    return f"{type(exc).__name__}: {kept[0] if kept else 'the file does not load'}"


def load_checkpoint(path):
    """Load an nn2mip checkpoint: ``(model in eval mode, meta)``.

    Raises ModelFileError for a missing file, a file that does not load with
    ``weights_only=True`` (arbitrary pickled objects included), a torch file that is not
    an nn2mip checkpoint, a newer version, or an unknown model class / mismatched state.
    """
    from nn2mip.models import registry

    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"{path}: no such file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ModelFileError(f"{path} is not an nn2mip checkpoint that loads safely (torch.load with "
                             f"weights_only=True refused it: {_first_line(exc)}). nn2mip never unpickles "
                             "arbitrary objects; save models with nn2mip.checkpoint.save_checkpoint or "
                             "torch.export.save") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelFileError(f"{path} is a torch file but not an nn2mip checkpoint (no 'format': {FORMAT!r}); "
                             "save models with nn2mip.checkpoint.save_checkpoint or torch.export.save")
    version = payload.get("version", 0)
    if not isinstance(version, int) or version > VERSION:
        raise ModelFileError(f"{path} has checkpoint version {version!r}; this nn2mip reads up to "
                             f"{VERSION}: upgrade nn2mip")
    missing = [k for k in ("class", "config", "state_dict") if k not in payload]
    if missing:
        raise ModelFileError(f"{path}: nn2mip checkpoint without {missing} (damaged or hand-made file)")
    # importing the model modules registers their classes
    import nn2mip.models.all  # noqa: F401

    cls_name = payload["class"]
    if not isinstance(cls_name, str) or cls_name not in registry:
        raise ModelFileError(f"{path} holds a model of class {cls_name!r}, which is not a registered nn2mip "
                             f"model class (known: {', '.join(sorted(registry.names())) or 'none'}); import "
                             "the module that registers it (nn2mip.models.register_model) before loading")
    cls = registry.get(cls_name)
    try:
        model = cls(**payload["config"])
        model.load_state_dict(payload["state_dict"])
    except Nn2mipError:
        raise
    except Exception as exc:
        raise ModelFileError(f"{path}: cannot rebuild {cls_name} from the checkpoint ({_first_line(exc)}); "
                             "was it written by a different version of the class?") from None
    model.eval()
    return model, payload.get("meta", {})


class _RefusingPickle:
    """Stands in for the ``pickle`` module inside torch's .pt2 reader: loading is refused."""

    def __getattr__(self, attr):
        return getattr(pickle, attr)

    @staticmethod
    def loads(*_args, **_kwargs):
        raise pickle.UnpicklingError("nn2mip refuses to unpickle arbitrary objects from a model file")

    load = loads


_PATCH_LOCK = threading.RLock()


@contextlib.contextmanager
def _weights_only_loading():
    """Within the block, ``torch.load`` always uses ``weights_only=True`` and pickle loading fails.

    The patch is process-wide (torch.export.load offers no hook), so a lock keeps two
    threads from interleaving: the second would otherwise save the first one's patched
    functions as "originals" and leave them installed after both blocks end.
    """
    with _PATCH_LOCK:
        yield from _patched_loading()


def _patched_loading():
    orig_load = torch.load

    def safe_load(f, *args, **kwargs):
        kwargs["weights_only"] = True
        return orig_load(f, *args, **kwargs)

    def refuse(*_args, **_kwargs):
        raise pickle.UnpicklingError("nn2mip refuses to unpickle custom objects from a model file")

    patched = [(torch, "load", safe_load)]
    try:
        from torch.export.pt2_archive import _package
        patched.append((_package, "pickle", _RefusingPickle()))
    except ImportError:  # older torch: its reader goes through torch.load only
        pass
    if hasattr(torch._C, "_pickle_load_obj"):
        patched.append((torch._C, "_pickle_load_obj", refuse))
    saved = [(obj, attr, getattr(obj, attr)) for obj, attr, _ in patched]
    try:
        for obj, attr, new in patched:
            setattr(obj, attr, new)
        yield
    finally:
        for obj, attr, old in saved:
            setattr(obj, attr, old)


def safe_export_load(path):
    """``torch.export.load(path)`` without unpickling arbitrary objects (see the module docstring)."""
    path = Path(path)
    try:
        return _export_load_bytes(path.read_bytes())  # a buffer: torch insists on a .pt2 suffix for paths
    except Exception as exc:
        raise ModelFileError(f"{path} does not load as a torch.export program (torch.export.save) without "
                             f"unpickling arbitrary objects: {_first_line(exc)}") from None


def _export_load_bytes(data: bytes):
    with _weights_only_loading():
        return torch.export.load(io.BytesIO(data))


class ExportedModel(torch.nn.Module):
    """A ``torch.export`` program as a module the planners can call, batch and pickle.

    An ``ExportedProgram`` cannot be called (``program.module()`` can), runs only the batch
    size it was exported with (one row, for a dynamics model nn2mip lowers), and does not
    survive pickling to a worker process (its graph renames a placeholder called ``input``
    and no longer matches its signature). This wrapper calls ``program.module()`` row by row
    on a batch (vectorised with ``torch.vmap``), lowers through the program itself (``nn2mip_lower``, so the
    MIP is exactly the exported function), and pickles as the program's saved bytes, read
    back with the same refusal to unpickle arbitrary objects as :func:`safe_export_load`.
    """

    def __init__(self, program):
        super().__init__()
        if not isinstance(program, torch.export.ExportedProgram):
            raise ModelFileError(f"ExportedModel wraps a torch.export.ExportedProgram, got {type(program).__name__}")
        user = [n for n in program.graph.nodes if n.op == "placeholder"
                and n.name in set(program.graph_signature.user_inputs)]
        if len(user) != 1:
            raise ModelFileError(f"the torch.export program takes {len(user)} inputs; a dynamics model takes one, "
                                 "the flat window concat(states, actions)")
        shape = getattr(user[0].meta.get("val"), "shape", ())
        if len(shape) == 2 and isinstance(shape[0], int) and shape[0] != 1:
            raise ModelFileError(f"the torch.export program was exported with a batch of {shape[0]} rows; nn2mip "
                                 "lowers the whole exported input, so export a dynamics model with a batch of one "
                                 "row, torch.export.export(model, (torch.zeros(1, n + m),))")
        self.program = program
        self.inner = program.module()
        #: whether the program runs one row at a time (exported with a static batch of 1)
        self.single_row = len(shape) == 2 and shape[0] == 1
        self.in_dim = int(shape[-1]) if len(shape) and isinstance(shape[-1], int) else None
        self._vmap = True

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.single_row or x.shape[0] == 1:
            return self.inner(x)
        if self._vmap:
            try:  # one row at a time, vectorised: the program sees (1, in) per row
                return torch.vmap(lambda row: self.inner(row[None])[0])(x)
            except Exception:  # an op without a batching rule: fall back to the loop, for good
                self._vmap = False
        return torch.cat([self.inner(x[i:i + 1]) for i in range(x.shape[0])])

    def train(self, mode: bool = True):
        """Only the flag: an exported program has no training mode (its module refuses ``train()``)."""
        self.training = bool(mode)
        return self

    def nn2mip_lower(self, **options):
        from nn2mip.lowering import find_frontend

        return find_frontend(self.program).lower(self.program, **options)

    def __reduce__(self):
        buf = io.BytesIO()
        torch.export.save(self.program, buf)
        return (_exported_model_from_bytes, (buf.getvalue(),))


def _exported_model_from_bytes(data: bytes) -> ExportedModel:
    return ExportedModel(_export_load_bytes(data))


def _zip_names(path: Path) -> list[str] | None:
    try:
        with zipfile.ZipFile(path) as z:
            return z.namelist()
    except (zipfile.BadZipFile, OSError):
        return None


def load_model(path):
    """Load a model file: ``(model, meta)`` for an nn2mip checkpoint, a ``torch.export`` program
    or an ONNX model (an ``onnx.ModelProto``).

    Checkpoints and programs are recognised from the content, not only the suffix; ONNX
    models by the suffix ``.onnx`` (protobuf has no signature), then parsed and checked.
    ``meta`` is ``{}`` for an exported program or an ONNX model. Anything else (text, random
    bytes, a numpy archive, a pickle) raises ModelFileError saying what the file is and what
    is expected.
    """
    path = Path(path)
    if not path.exists():
        raise ModelFileError(f"{path}: no such file")
    if path.is_dir():
        raise ModelFileError(f"{path} is a directory, not a model file")
    if path.suffix.lower() == ".onnx":
        from nn2mip.frontends import onnx as onnx_frontend

        return onnx_frontend.load(path), {}
    names = _zip_names(path)
    expected = ("expected an nn2mip checkpoint (nn2mip.checkpoint.save_checkpoint, .pt), a torch.export "
                "program (torch.export.save, .pt2) or an ONNX model (.onnx)")
    if names is None:
        raise ModelFileError(f"{path} is not a model file (not a zip archive: text, raw bytes, a plain pickle "
                             f"or a legacy torch.save file); {expected}")
    base = {n.split("/", 1)[1] for n in names if "/" in n}
    if "archive_format" in base or any(n.startswith("models/") and n.endswith(".json") for n in base):
        return safe_export_load(path), {}
    if "data.pkl" in base:
        return load_checkpoint(path)
    if names and all(n.endswith(".npy") for n in names):
        raise ModelFileError(f"{path} is a numpy archive (.npz: {', '.join(names[:4])}), not a model; data "
                             f"sets load with nn2mip.data.load_dataset; {expected}")
    raise ModelFileError(f"{path} is a zip archive but not a model file (members: {', '.join(names[:4])}); "
                         f"{expected}")
