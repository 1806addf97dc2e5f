"""Symbiotic Organisms Search (Cheng and Prayogo, 2014): mutualism, commensalism and parasitism.

The phases run synchronously over the whole population (one vectorised evaluation each) instead of
organism by organism; acceptance stays greedy, as in the original.
"""

from __future__ import annotations

import numpy as np

from planner.paths.metaheuristics.base import Metaheuristic, Search
from planner.paths.metaheuristics.de import distinct_partners


class SymbioticOrganisms(Metaheuristic):
    """Each iteration costs 4 P evaluations: mutualism (2 P), commensalism (P), parasitism (P)."""

    name = "sos"

    def _search(self) -> Search:
        pop = self._initial_population()
        fit = yield pop
        n, dim = pop.shape
        rows = np.arange(n)
        for _ in range(self.iterations):
            # mutualism: i and a partner j both move towards the best, relative to their mutual vector
            j = distinct_partners(n, 1, self.rng)[:, 0]
            mutual = 0.5 * (pop + pop[j])
            bf1 = self.rng.integers(1, 3, (n, 1))
            bf2 = self.rng.integers(1, 3, (n, 1))
            new_i = self.clip(pop + self.rng.random((n, dim)) * (self.best_x - mutual * bf1))
            new_j = self.clip(pop[j] + self.rng.random((n, dim)) * (self.best_x - mutual * bf2))
            f = yield np.vstack([new_i, new_j])
            fi, fj = f[:n], f[n:]
            better = fi < fit
            pop[better], fit[better] = new_i[better], fi[better]
            for k in rows:  # partners may repeat: accept in order, each against the current partner
                if fj[k] < fit[j[k]]:
                    pop[j[k]], fit[j[k]] = new_j[k], fj[k]
            # commensalism: i benefits from j
            j = distinct_partners(n, 1, self.rng)[:, 0]
            new_i = self.clip(pop + self.rng.uniform(-1.0, 1.0, (n, dim)) * (self.best_x - pop[j]))
            f = yield new_i
            better = f < fit
            pop[better], fit[better] = new_i[better], f[better]
            # parasitism: a mutated copy of i replaces j if it is fitter
            j = distinct_partners(n, 1, self.rng)[:, 0]
            mask = self.rng.random((n, dim)) < self.rng.random((n, 1))
            mask[rows, self.rng.integers(0, dim, n)] = True
            parasite = np.where(mask, self.uniform((n, dim)), pop)
            f = yield parasite
            for k in rows:
                if f[k] < fit[j[k]]:
                    pop[j[k]], fit[j[k]] = parasite[k], f[k]
            self._end_iteration()
