"""Sampling planners: random shooting, MPPI and CEM, vectorised in torch.

Each scores whole action sequences with :func:`nn2mip.control.rollout.rollout` and the
shared :class:`~nn2mip.control.costs.Cost`. Budgets: ``iterations`` rounds of sampling,
or, when ``time_budget`` (seconds) is given, as many rounds as fit in it (at least one) —
so planners can be compared at equal wall-clock. Discrete actions (``action_values``):
samples are drawn from those values, with per-step, per-dimension categorical
probabilities that MPPI/CEM refit. Seeded: same seed, same plans.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from nn2mip.control.base import Planner
from nn2mip.control.rollout import model_dtype, rollout


class _Sampler(Planner):
    """Common machinery: seeding, the time budget, the incumbent, discrete sampling."""

    def __init__(self, model, *, samples: int, iterations: int, time_budget: float | None = None,
                 seed: int = 0, **kw):
        super().__init__(model, **kw)
        if samples < 1 or iterations < 1:
            raise ValueError("samples and iterations must be >= 1")
        self.samples = int(samples)
        self.iterations = int(iterations)
        self.time_budget = time_budget
        self.seed = int(seed)
        self.gen = torch.Generator().manual_seed(self.seed)
        self.dtype = model_dtype(model)
        self._lo = torch.as_tensor(self.action_low, dtype=self.dtype)
        self._hi = torch.as_tensor(self.action_high, dtype=self.dtype)

    def reset(self) -> None:
        super().reset()
        self.gen = torch.Generator().manual_seed(self.seed)

    def _score(self, states, actions, goal, plans: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.cost.torch(rollout(self.model, states, actions, plans), goal, plans)

    def _rounds(self):
        """Yield round numbers until the iteration count or the time budget is spent."""
        start = time.perf_counter()
        k = 0
        while True:
            yield k
            k += 1
            if self.time_budget is None:
                if k >= self.iterations:
                    return
            elif time.perf_counter() - start >= self.time_budget:
                return

    # discrete actions: probabilities (H, A, V) over self.action_values
    def _sample_discrete(self, probs: torch.Tensor, n: int):
        h, a, v = probs.shape
        idx = torch.multinomial(probs.reshape(-1, v), n, replacement=True, generator=self.gen)  # (H*A, n)
        idx = idx.T.reshape(n, h, a)
        vals = torch.as_tensor(self.action_values, dtype=self.dtype)
        return vals[idx], idx

    def _initial_probs(self, warm):
        v = len(self.action_values)
        probs = torch.full((self.horizon, self.action_dim, v), 1.0 / v, dtype=self.dtype)
        if warm is not None:
            # lean toward the shifted previous plan without forgetting the other values
            idx = np.abs(np.asarray(warm)[..., None] - self.action_values).argmin(-1)
            onehot = torch.nn.functional.one_hot(torch.as_tensor(idx), v).to(self.dtype)
            probs = 0.5 * probs + 0.5 * onehot
        return probs

    def _discrete_search(self, states, actions, goal, warm, t0, refit):
        """Rounds of categorical sampling over ``action_values``: ``refit(probs, costs, idx)``
        returns the next probabilities and the index of the round's cheapest plan; the
        cheapest plan seen is returned (shared by MPPI and CEM)."""
        probs = self._initial_probs(warm)
        best, best_cost, n, rounds = None, np.inf, 0, 0
        for rounds in self._rounds():
            plans, idx = self._sample_discrete(probs, self.samples)
            c = self._score(states, actions, goal, plans)
            n += len(plans)
            probs, i = refit(probs, c, idx)
            if float(c[i]) < best_cost:
                best, best_cost = plans[i].clone(), float(c[i])
        return self._finish(best, best_cost, rounds + 1, t0, n)

    def _finish(self, best, best_cost, rounds, t0, evaluated):
        self.last_stats = {"planner": self.name, "seconds": time.perf_counter() - t0,
                           "objective": float(best_cost), "status": "feasible",
                           "iterations": rounds, "evaluated": evaluated}
        return best.double().numpy()


class RandomShooting(_Sampler):
    """Random shooting: sample ``samples`` uniform sequences per round, keep the best seen.

    Defaults: 1000 samples, 1 round (or rounds until ``time_budget``).
    """

    name = "random"

    def __init__(self, model, *, samples: int = 1000, iterations: int = 1, **kw):
        super().__init__(model, samples=samples, iterations=iterations, **kw)

    def _plan(self, states, actions, goal):
        t0 = time.perf_counter()
        best, best_cost, n, rounds = None, np.inf, 0, 0
        for rounds in self._rounds():
            if self.action_values is not None:
                v = len(self.action_values)
                probs = torch.full((self.horizon, self.action_dim, v), 1.0 / v, dtype=self.dtype)
                plans, _ = self._sample_discrete(probs, self.samples)
            else:
                u = torch.rand((self.samples, self.horizon, self.action_dim), generator=self.gen, dtype=self.dtype)
                plans = self._lo + (self._hi - self._lo) * u
            if rounds == 0 and self.previous is not None:
                plans[0] = torch.as_tensor(self.warm_start(), dtype=self.dtype)
            c = self._score(states, actions, goal, plans)
            n += len(plans)
            i = int(torch.argmin(c))
            if float(c[i]) < best_cost:
                best, best_cost = plans[i].clone(), float(c[i])
        return self._finish(best, best_cost, rounds + 1, t0, n)


class MPPI(_Sampler):
    """Model-predictive path integral control (Williams et al. 2017).

    Each round samples ``samples`` sequences around the mean (Gaussian noise of std
    ``noise * (high - low)``, clipped to the action box), and moves the mean to the
    average of the samples weighted by ``exp(-(cost - min cost) / temperature)``; the
    mean starts from the shifted previous plan (or the middle of the box). The answer
    is the best sequence evaluated (the mean included). Defaults: 500 samples, 5 rounds,
    noise 0.2, temperature 0.1 of the round's cost spread (``relative_temperature``).
    Discrete actions: per-step categorical probabilities, refitted to the weighted counts.
    """

    name = "mppi"

    def __init__(self, model, *, samples: int = 500, iterations: int = 5, noise: float = 0.2,
                 temperature: float = 0.1, relative_temperature: bool = True, **kw):
        super().__init__(model, samples=samples, iterations=iterations, **kw)
        self.noise = float(noise)
        self.temperature = float(temperature)
        self.relative_temperature = relative_temperature

    def _weights(self, c: torch.Tensor) -> torch.Tensor:
        spread = float(c.max() - c.min()) if self.relative_temperature else 1.0
        lam = max(self.temperature * spread, 1e-12)
        return torch.softmax(-(c - c.min()) / lam, dim=0)

    def _plan(self, states, actions, goal):
        t0 = time.perf_counter()
        warm = self.warm_start()
        if self.action_values is not None:
            def refit(probs, c, idx):
                w = self._weights(c)
                onehot = torch.nn.functional.one_hot(idx, probs.shape[-1]).to(self.dtype)
                return 0.9 * (w[:, None, None, None] * onehot).sum(0) + 0.1 / probs.shape[-1], int(torch.argmin(c))
            return self._discrete_search(states, actions, goal, warm, t0, refit)
        best, best_cost, n, rounds = None, np.inf, 0, 0
        mean = (torch.as_tensor(warm, dtype=self.dtype) if warm is not None
                else ((self._lo + self._hi) / 2).expand(self.horizon, -1).clone())
        std = self.noise * (self._hi - self._lo)
        for rounds in self._rounds():
            eps = torch.randn((self.samples, self.horizon, self.action_dim), generator=self.gen, dtype=self.dtype)
            plans = torch.clamp(mean + eps * std, self._lo, self._hi)
            plans[0] = mean  # the mean is always a candidate
            c = self._score(states, actions, goal, plans)
            n += len(plans)
            i = int(torch.argmin(c))
            if float(c[i]) < best_cost:
                best, best_cost = plans[i].clone(), float(c[i])
            mean = (self._weights(c)[:, None, None] * plans).sum(0)
        c = self._score(states, actions, goal, mean[None])
        if float(c[0]) < best_cost:
            best, best_cost = mean, float(c[0])
        return self._finish(best, best_cost, rounds + 1, t0, n + 1)


class CEM(_Sampler):
    """Cross-entropy method (Rubinstein 2013).

    Each round samples ``samples`` sequences from a Gaussian (clipped to the box), keeps
    the ``elites`` cheapest, and refits mean and std to them (``momentum`` keeps part of
    the old ones; the std never drops below ``min_std * (high - low)``). Starts from the
    shifted previous plan with std ``init_std * (high - low)``. Defaults: 500 samples,
    50 elites, 5 rounds (refits), init_std 0.3, momentum 0.1, min_std 0.01. Discrete
    actions: categorical probabilities refitted to the elites' frequencies.
    """

    name = "cem"

    def __init__(self, model, *, samples: int = 500, elites: int = 50, iterations: int = 5,
                 init_std: float = 0.3, momentum: float = 0.1, min_std: float = 0.01, **kw):
        super().__init__(model, samples=samples, iterations=iterations, **kw)
        if not 1 <= elites <= samples:
            raise ValueError(f"elites must be in [1, samples={samples}]; got {elites}")
        self.elites = int(elites)
        self.init_std, self.momentum, self.min_std = float(init_std), float(momentum), float(min_std)

    def _plan(self, states, actions, goal):
        t0 = time.perf_counter()
        warm = self.warm_start()
        if self.action_values is not None:
            def refit(probs, c, idx):
                el = torch.topk(c, self.elites, largest=False).indices
                freq = torch.nn.functional.one_hot(idx[el], probs.shape[-1]).to(self.dtype).mean(0)
                probs = self.momentum * probs + (1 - self.momentum) * freq
                return 0.98 * probs + 0.02 / probs.shape[-1], int(el[0])  # never rule a value out for good
            return self._discrete_search(states, actions, goal, warm, t0, refit)
        best, best_cost, n, rounds = None, np.inf, 0, 0
        width = self._hi - self._lo
        mean = (torch.as_tensor(warm, dtype=self.dtype) if warm is not None
                else ((self._lo + self._hi) / 2).expand(self.horizon, -1).clone())
        std = (self.init_std * width).expand(self.horizon, -1).clone()
        for rounds in self._rounds():
            eps = torch.randn((self.samples, self.horizon, self.action_dim), generator=self.gen, dtype=self.dtype)
            plans = torch.clamp(mean + eps * std, self._lo, self._hi)
            plans[0] = mean
            c = self._score(states, actions, goal, plans)
            n += len(plans)
            el = torch.topk(c, self.elites, largest=False).indices
            i = int(el[0])
            if float(c[i]) < best_cost:
                best, best_cost = plans[i].clone(), float(c[i])
            e = plans[el]
            mean = self.momentum * mean + (1 - self.momentum) * e.mean(0)
            new_std = e.std(0, unbiased=False) if self.elites > 1 else std
            std = torch.maximum(self.momentum * std + (1 - self.momentum) * new_std, self.min_std * width)
        return self._finish(best, best_cost, rounds + 1, t0, n)
