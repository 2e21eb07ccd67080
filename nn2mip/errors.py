"""Errors raised by nn2mip.

Every error names the problem and, where there is one, the fix. They all derive
from :class:`Nn2mipError` so callers can catch the family at once.
"""

from __future__ import annotations


class Nn2mipError(Exception):
    """Base class of all nn2mip errors."""


class UnsupportedModelError(Nn2mipError, TypeError):
    """A model, layer or op that no frontend can lower.

    The message names the layer/op, where it sits in the model, and what is supported.
    """


class MissingBoundsError(Nn2mipError, ValueError):
    """A ReLU unit whose pre-activation bound is infinite: big-M needs finite bounds.

    Fix: pass ``input_bounds=(lo, hi)`` (or ``state_bounds`` / ``action_bounds``) so the
    bound passes can propagate finite bounds to every unit.
    """


class ShapeError(Nn2mipError, ValueError):
    """Arrays whose shapes disagree with the graph or the program."""


class IRLintError(Nn2mipError, AssertionError):
    """The IR graph broke one of its invariants (found by ``Graph.lint``)."""


class PassError(Nn2mipError, RuntimeError):
    """A pass changed the function the graph computes (found in ``debug=True`` mode)."""


class PipelineError(Nn2mipError, ValueError):
    """A pass pipeline spec that cannot be built (bad syntax, an unknown option of a pass)."""


class ModelFileError(Nn2mipError, ValueError):
    """A file that is not a model nn2mip can load (wrong format, or not trusted)."""


class SolverError(Nn2mipError, RuntimeError):
    """A solver that cannot be loaded or used, with the way to make it work."""


class RegistryError(Nn2mipError, KeyError):
    """An unknown or duplicate name in one of nn2mip's registries."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


def run_script(main, script: str) -> None:
    """``sys.exit(main())`` for an example script: an nn2mip error, or a refused overwrite /
    missing file, becomes one line ``SCRIPT: error: ...`` on stderr and exit code 2."""
    import sys
    from pathlib import Path

    try:
        sys.exit(main())
    except (Nn2mipError, FileExistsError, FileNotFoundError) as exc:
        print(f"{Path(script).name}: error: {exc}", file=sys.stderr)
        sys.exit(2)
