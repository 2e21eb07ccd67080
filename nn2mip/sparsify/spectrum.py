"""A spectrum of models at decreasing ReLU budgets, as the sparsification rounds produce it."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from nn2mip.errors import ModelFileError
from nn2mip.fileio import atomic_path, check_writable

INDEX = "spectrum.json"


def count_relus(model) -> int:
    """Eval-mode ReLU units of a model: gated units of kind ReLU plus the units after ``nn.ReLU`` layers."""
    from torch import nn

    from nn2mip.sparsify.gates import relu_count

    if callable(getattr(model, "relu_count", None)):  # models that know their own structure (DynamicsMLP)
        return int(model.relu_count())
    n = relu_count(model)
    if isinstance(model, nn.Sequential):
        mods = list(model.modules())
        last_width = None
        for m in mods:
            if isinstance(m, nn.Linear):
                last_width = m.out_features
            elif isinstance(m, nn.ReLU) and last_width is not None:
                n += last_width
    return n


@dataclass
class Spectrum:
    """Models from the sparsification rounds, most ReLUs first.

    Attributes:
        models: eval-mode torch models; ``models[0]`` is the full (all-ReLU) model.
        budgets: the ReLU budget ``eps_k`` each model was made for (the full model's is its unit count).
        relu_counts: the eval-mode ReLU count of each model (``<= budgets``).
        val_errors: validation loss of each model (MSE for ``(X, Y)`` data).
        meta: free-form JSON-able facts of the run (method, hyper-parameters, timings).
        model_meta: per-model checkpoint metadata as :meth:`load` read it (``{}`` for models
            added in memory), e.g. the normalisation or training facts ``meta_fn`` stored.

    ``spectrum[k]`` is the model made for budget ``k``, or else the one with the most ReLUs
    among those with at most ``k``.
    """

    models: list = field(default_factory=list)
    budgets: list = field(default_factory=list)
    relu_counts: list = field(default_factory=list)
    val_errors: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    model_meta: list = field(default_factory=list)

    def add(self, model, budget: int, val_error: float, meta: dict | None = None) -> None:
        n = count_relus(model)
        if n > budget:
            raise AssertionError(f"a model for ReLU budget {budget} has {n} ReLUs in evaluation mode")
        self.models.append(model)
        self.budgets.append(int(budget))
        self.relu_counts.append(int(n))
        self.val_errors.append(float(val_error))
        self.model_meta.append(dict(meta or {}))

    def __len__(self) -> int:
        return len(self.models)

    def __iter__(self):
        return iter(self.models)

    def index_of(self, k: int) -> int:
        """Position of the model ``spectrum[k]`` returns."""
        exact = [i for i, b in enumerate(self.budgets) if b == k]
        if exact:
            return exact[-1]
        fits = [i for i, n in enumerate(self.relu_counts) if n <= k]
        if not fits:
            raise KeyError(f"no model in this spectrum has at most {k} ReLUs; ReLU counts: {self.relu_counts}")
        best = max(self.relu_counts[i] for i in fits)
        return min((i for i in fits if self.relu_counts[i] == best), key=lambda i: self.val_errors[i])

    def __getitem__(self, k: int):
        return self.models[self.index_of(int(k))]

    def table(self) -> str:
        """A text table of budget, ReLU count and validation error."""
        lines = [f"{'budget':>8} {'relus':>7} {'val error':>12}"]
        for b, n, e in zip(self.budgets, self.relu_counts, self.val_errors):
            lines.append(f"{b:>8} {n:>7} {e:>12.4g}")
        return "\n".join(lines)

    # ------------------------------------------------------------------ files
    def save(self, directory, force: bool = False, meta: dict | None = None, meta_fn=None) -> Path:
        """Write one nn2mip checkpoint per model and a JSON index ``spectrum.json`` into ``directory``.

        ``meta`` is stored in every checkpoint and the index; ``meta_fn(model) -> dict`` adds
        per-model checkpoint metadata (e.g. ``nn2mip.train.checkpoint_meta``).

        Refuses to overwrite an existing spectrum without ``force``. The model classes must
        be registered with ``nn2mip.models.register_model``.
        """
        from nn2mip.checkpoint import save_checkpoint

        d = Path(directory)
        check_writable(d / INDEX, force=force)
        d.mkdir(parents=True, exist_ok=True)
        files = []
        for i, (m, b, n, e) in enumerate(zip(self.models, self.budgets, self.relu_counts, self.val_errors)):
            name = f"model_{i:02d}_relu{n}.pt"
            extra = dict(self.model_meta[i]) if i < len(self.model_meta) else {}
            extra.update(meta_fn(m) if meta_fn is not None else {})
            save_checkpoint(d / name, m, meta={**extra, **(meta or {}), "budget": b, "relu_count": n,
                                               "val_error": e}, force=force)
            files.append(name)
        index = {"format": "nn2mip-spectrum", "version": 1, "files": files, "budgets": self.budgets,
                 "relu_counts": self.relu_counts,
                 "val_errors": [e if math.isfinite(e) else None for e in self.val_errors],
                 "meta": {**self.meta, **(meta or {})}}
        with atomic_path(d / INDEX, force=force) as tmp:
            tmp.write_text(json.dumps(index, indent=2))
        return d

    @classmethod
    def load(cls, directory) -> "Spectrum":
        """Read a spectrum written by :meth:`save`."""
        from nn2mip.checkpoint import load_checkpoint

        d = Path(directory)
        path = d / INDEX
        if not path.exists():
            raise ModelFileError(f"{d} holds no spectrum ({INDEX} is missing); write one with Spectrum.save "
                                 "or `nn2mip sparsify ... -o DIR`")
        try:
            index = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ModelFileError(f"{path} is not valid JSON: {exc}") from exc
        if index.get("format") != "nn2mip-spectrum":
            raise ModelFileError(f"{path} is not an nn2mip spectrum index")
        spec = cls(meta=index.get("meta", {}))
        for name, b, n, e in zip(index["files"], index["budgets"], index["relu_counts"], index["val_errors"]):
            model, model_meta = load_checkpoint(d / name)
            spec.models.append(model)
            spec.model_meta.append(dict(model_meta))
            spec.budgets.append(int(b))
            spec.relu_counts.append(int(n))
            spec.val_errors.append(float("nan") if e is None else float(e))
        return spec
