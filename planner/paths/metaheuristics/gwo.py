"""The Grey Wolf Optimizer (Mirjalili, Mirjalili and Lewis, 2014)."""

from __future__ import annotations

import numpy as np

from planner.paths.metaheuristics.base import Metaheuristic, Search


class GreyWolf(Metaheuristic):
    """Wolves move to the mean of three pulls towards the alpha, beta and delta; a falls from 2 to 0."""

    name = "gwo"

    def _search(self) -> Search:
        pop = self._initial_population()
        fit = yield pop
        n = self.population
        for t in range(self.iterations):
            a = 2.0 * (1.0 - t / self.iterations)
            leaders = pop[np.argsort(fit, kind="stable")[:3]]
            moved = np.zeros_like(pop)
            for lead in leaders:
                A = 2.0 * a * self.rng.random((n, self.dim)) - a
                C = 2.0 * self.rng.random((n, self.dim))
                moved += lead - A * np.abs(C * lead - pop)
            pop = self.clip(moved / 3.0)
            fit = yield pop
            self._end_iteration()
