"""How big a horizon-unrolled program will be, estimated before it is built.

Building a :class:`~nn2mip.program.Program` costs time and memory in two ways: the MIP
itself grows linearly with the horizon (per step: the model's weights, and a few variables
and rows per ReLU), and bound propagation through time carries every predicted state as a
linear form over the plan's free variables (the initial window when it is free, and the
actions ``u_0..u_t``), so its work and memory grow with the *square* of the horizon. A
16-unit model at H = 10,000 would need about 25 GB for those forms alone.

:func:`estimate` gives both from the lowered graph; :func:`check` refuses a program past
a limit, naming the figures and how to go on (``max_size=None`` / ``--max-size``).
"""

from __future__ import annotations

from dataclasses import dataclass

from nn2mip.errors import Nn2mipError

#: default limit on :attr:`Estimate.size`; a 400-ReLU pushing model at H = 10 is about 2e6
DEFAULT_MAX_SIZE = 50_000_000


class ProgramTooLargeError(Nn2mipError, MemoryError):
    """A program whose estimated size is past the limit (``max_size``)."""


@dataclass
class Estimate:
    """Upper estimates (stable-ReLU removal usually lowers the MIP's counts)."""

    horizon: int
    variables: int
    rows: int
    nonzeros: int
    #: coefficients of the linear forms that bound propagation through time carries
    form_coefficients: int

    @property
    def size(self) -> int:
        """MIP nonzeros plus bound-propagation coefficients: the figure the limit applies to."""
        return self.nonzeros + self.form_coefficients

    @property
    def form_bytes(self) -> int:
        return 8 * self.form_coefficients

    def __str__(self) -> str:
        return (f"horizon {self.horizon}: about {self.variables:,} variables, {self.rows:,} rows, "
                f"{self.nonzeros:,} nonzeros, and {self.form_coefficients:,} bound-propagation coefficients "
                f"(~{self.form_bytes / 2**30:.1f} GiB)")


def estimate(graph, horizon: int, state_dim: int, action_dim: int, history: int = 1,
             initial_fixed: bool = False, bounds_through_time: bool = True) -> Estimate:
    """The size of ``graph`` (the lowered one-step model) unrolled over ``horizon`` steps."""
    s = graph.summary()
    H, n, m, h = int(horizon), int(state_dim), int(action_dim), int(history)
    per_step_vars = 3 * s.relu + s.id + n + m  # ReLU: output, binary, slack; id units; state, action
    per_step_rows = 4 * s.relu + n
    per_step_nz = s.nonzeros + 9 * s.relu + 2 * n
    forms = 0
    if bounds_through_time:
        free0 = 0 if initial_fixed else h * n + (h - 1) * m  # the initial window's free entries
        columns = H * free0 + m * H * (H + 1) // 2  # sum over steps of the free variables so far
        units = s.affine_units + s.relu + s.id + n  # forms per step: each unit's, while it is built
        forms = 2 * n * columns + 2 * units * (free0 + m * H)  # every state's (lo, hi) forms + the widest step's
    window = h * n + (h - 1) * m  # the initial window's variables
    return Estimate(H, H * per_step_vars + window, H * per_step_rows, H * per_step_nz, int(forms))


def check(est: Estimate, max_size: int | None) -> None:
    """Raise :class:`ProgramTooLargeError` when ``est.size`` exceeds ``max_size`` (None: no limit)."""
    if max_size is None or est.size <= max_size:
        return
    raise ProgramTooLargeError(f"the program would be too large to build: {est} — size {est.size:,} is past the "
                               f"limit of {int(max_size):,}; shorten the horizon, or raise the limit (max_size= in "
                               "the API, --max-size on the command line; None / 0 for no limit)")
