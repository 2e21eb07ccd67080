"""ReLU formulations, a choice of emission: ``nn2mip.compile(..., formulation=NAME)``.

* ``"bigm"`` (:class:`BigM`, the default): the paper's big-M rows, one binary per unstable ReLU.
* ``"ideal"`` (:class:`Ideal`): big-M plus the ideal-formulation inequalities of Anderson et
  al. (2020) over each unstable ReLU's input box, separated in rounds at the root LP before
  every solve.
* ``"sos1"`` (:class:`Sos1`): ``x = y - s`` with an SOS1 set ``{y, s}``, no big-M (CBC with
  finite bounds, Gurobi).
* ``"gurobi-max"`` (:class:`GurobiMax`): Gurobi's general constraint ``y = max_(x, 0)``
  (``solver="gurobi"`` through gurobipy).
* ``"partition"`` (:class:`Partition`): big-M plus the partition-based rows of Tsay et al.
  (2021), ``Partition(n=2)`` parts of each unstable ReLU's inputs, written at emission.

:data:`FORMULATIONS` maps a name to its class; :func:`get_formulation` takes a name or an
instance (``Ideal(rounds=5, time_budget=0.5)``).
"""

from __future__ import annotations

from nn2mip.errors import Nn2mipError
from nn2mip.formulations.base import CutReport, Formulation
from nn2mip.formulations.bigm import BigM
from nn2mip.formulations.ideal import Ideal
from nn2mip.formulations.partition import Partition, PartitionError
from nn2mip.formulations.sos1 import GurobiMax, Sos1

#: formulation name -> class
FORMULATIONS = {BigM.name: BigM, Ideal.name: Ideal}
FORMULATIONS[Partition.name] = Partition
FORMULATIONS.update({Sos1.name: Sos1, GurobiMax.name: GurobiMax})


class FormulationError(Nn2mipError, ValueError):
    """An unknown formulation name."""


def get_formulation(formulation) -> Formulation:
    """A :class:`Formulation` from its name (``"bigm"``, ``"ideal"``) or an instance."""
    if isinstance(formulation, Formulation):
        return formulation
    key = formulation.lower() if isinstance(formulation, str) else formulation
    if key not in FORMULATIONS:
        raise FormulationError(f"unknown formulation {formulation!r}; choose one of {', '.join(FORMULATIONS)}")
    return FORMULATIONS[key]()


__all__ = ["FORMULATIONS", "BigM", "CutReport", "Formulation", "FormulationError", "Ideal", "get_formulation"]
__all__ += ["GurobiMax", "Partition", "PartitionError", "Sos1"]
