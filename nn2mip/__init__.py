"""nn2mip: compile sparsified ReLU dynamics models into mixed-integer programs.

The pipeline: a torch model -> :func:`lower` (frontend + passes) -> :class:`~nn2mip.ir.Graph`
-> :func:`compile` (horizon-unrolled python-mip model) -> ``Program.solve``.
"""

from nn2mip.errors import (
    MissingBoundsError,
    ModelFileError,
    Nn2mipError,
    ShapeError,
    SolverError,
    UnsupportedModelError,
)
from nn2mip.ir import ID, RELU, ZERO, Graph
from nn2mip.lowering import lower

__version__ = "0.1.0"


def compile(model, horizon: int | None = None, **kwargs):  # noqa: A001 - the API name the user asked for
    """Compile a model into a :class:`~nn2mip.program.Program` (see its docstring)."""
    from nn2mip.program import compile_program

    return compile_program(model, horizon=horizon, **kwargs)


__all__ = ["compile", "lower", "Graph", "RELU", "ID", "ZERO", "Nn2mipError", "MissingBoundsError",
           "UnsupportedModelError", "ShapeError", "SolverError", "ModelFileError", "__version__"]
