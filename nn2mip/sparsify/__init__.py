"""Sparsification of ReLU networks (paper §3.2-3.4) and the L1 channel-pruning baseline.

* :class:`GatedActivation`: per-unit ReLU / identity / zero choice, relaxed with Gumbel-softmax.
* :class:`SparseMLP`: an ``nn.Sequential`` MLP of gated units (lowers with ``nn2mip.lower``).
* :func:`sparsify`: rounds of rank-and-fix plus fine-tuning -> a :class:`Spectrum` of models.
* :func:`prune_l1`: L1-norm channel pruning (Li et al. 2016) at the same ReLU counts.
"""

from nn2mip.sparsify.gates import FixedGate, GatedActivation, gates_of, relu_count
from nn2mip.sparsify.modules import PrunedMLP, SparseMLP
from nn2mip.sparsify.prune import prune_l1
from nn2mip.sparsify.rounds import fix_round, freeze_kinds, sparsify
from nn2mip.sparsify.spectrum import Spectrum, count_relus
from nn2mip.sparsify.training import (
           SparsifyError,
           evaluate,
           fit,
           gate_regularizer,
           mse_loss,
           weight_regularizer,
)

__all__ = ["GatedActivation", "FixedGate", "SparseMLP", "PrunedMLP", "sparsify", "prune_l1", "Spectrum", "SparsifyError",
           "gates_of", "relu_count", "count_relus", "fix_round", "freeze_kinds", "fit", "evaluate", "mse_loss",
           "gate_regularizer", "weight_regularizer"]
