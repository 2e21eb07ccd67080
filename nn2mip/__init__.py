"""nn2mip: compile sparsified ReLU dynamics models into mixed-integer programs.

The pipeline: a torch model -> :func:`lower` (frontend + passes) -> :class:`~nn2mip.ir.Graph`
-> :func:`compile` (horizon-unrolled python-mip model) -> ``Program.solve``.

``import nn2mip`` is cheap: the public names below load their modules on first use (so
``nn2mip --help`` starts fast), and no task, gym or RL package is imported until a task,
an environment or a baseline is asked for.
"""

from __future__ import annotations

import importlib

from nn2mip.errors import (
    MissingBoundsError,
    ModelFileError,
    Nn2mipError,
    ShapeError,
    SolverError,
    UnsupportedModelError,
)

__version__ = "0.1.0"  # the one place the version is written (pyproject.toml reads it)

# public name -> the module that defines it, imported on first access
_LAZY = {"lower": "nn2mip.lowering", "Graph": "nn2mip.ir", "RELU": "nn2mip.ir", "ID": "nn2mip.ir",
         "ZERO": "nn2mip.ir"}
# submodules that ``import nn2mip`` used to load eagerly: ``nn2mip.ir.Graph`` after a bare
# ``import nn2mip`` keeps working (other submodules are imported as usual, by name)
_LAZY_MODULES = ("ir", "lowering")

TYPE_CHECKING = False  # typing.TYPE_CHECKING without importing typing (start-up time)
if TYPE_CHECKING:  # for type checkers and IDEs: the names as eager imports
    from nn2mip.ir import ID, RELU, ZERO, Graph
    from nn2mip.lowering import lower


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later lookups skip this hook
        return value
    if name in _LAZY_MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


def compile(model, horizon: int | None = None, **kwargs):  # noqa: A001 - the API name the user asked for
    """Compile a model into a :class:`~nn2mip.program.Program` (see its docstring)."""
    from nn2mip.program import compile_program

    return compile_program(model, horizon=horizon, **kwargs)


__all__ = ["compile", "lower", "Graph", "RELU", "ID", "ZERO", "Nn2mipError", "MissingBoundsError",
           "UnsupportedModelError", "ShapeError", "SolverError", "ModelFileError", "__version__"]
