"""Differential Evolution, DE/rand/1/bin (Storn and Price): mutation of eq. 10, binomial crossover,
greedy one-to-one selection."""

from __future__ import annotations

import numpy as np

from planner.paths.metaheuristics.base import FloatArray, Metaheuristic, Search


def distinct_partners(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """For each of n members, k distinct other member indices (n, k)."""
    keys = rng.random((n, n))
    np.fill_diagonal(keys, np.inf)
    return np.argsort(keys, axis=1)[:, :k]


def de_trial(
    pop: FloatArray, scale: float, crossover: float, rng: np.random.Generator
) -> FloatArray:
    """Trial vectors: v_i = x_r1 + F (x_r2 - x_r3) (eq. 10), then binomial crossover with x_i."""
    n, dim = pop.shape
    r = distinct_partners(n, 3, rng)
    mutant = pop[r[:, 0]] + scale * (pop[r[:, 1]] - pop[r[:, 2]])
    take = rng.random((n, dim)) < crossover
    take[np.arange(n), rng.integers(0, dim, n)] = True  # at least one coordinate from the mutant
    return np.where(take, mutant, pop)


class DifferentialEvolution(Metaheuristic):
    """Standalone DE: every iteration is one generation of P trials."""

    name = "de"
    scale: float = 0.6  # F of eq. 10
    crossover: float = 0.9  # CR

    def _search(self) -> Search:
        pop = self._initial_population()
        fit = yield pop
        for _ in range(self.iterations):
            trial = self.repair(de_trial(pop, self.scale, self.crossover, self.rng), pop)
            trial_fit = yield trial
            better = trial_fit <= fit
            pop[better], fit[better] = trial[better], trial_fit[better]
            self._end_iteration()
