"""The big-M formulation: the rows ``nn2mip.emit`` writes for every unstable ReLU, nothing more."""

from __future__ import annotations

from nn2mip.formulations.base import Formulation


class BigM(Formulation):
    """One binary ``a`` per unstable ReLU ``x+ = max(0, x)`` with ``l < x < u``:
    ``x+ <= x - l (1 - a)``, ``x+ >= x``, ``x+ <= u a``, ``x+ >= 0`` (the default)."""

    name = "bigm"
