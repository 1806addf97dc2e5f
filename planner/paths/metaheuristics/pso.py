"""Particle Swarm Optimization with the constriction coefficients of Clerc and Kennedy (2002)."""

from __future__ import annotations

import numpy as np

from planner.paths.metaheuristics.base import Metaheuristic, Search


class ParticleSwarm(Metaheuristic):
    """Global-best PSO: v = w v + c1 r1 (p_i - x) + c2 r2 (g - x), speed clamped to a share of the box."""

    name = "pso"
    inertia: float = 0.7298
    cognitive: float = 1.49618
    social: float = 1.49618
    max_velocity: float = 0.2  # share of the box width per iteration

    def _search(self) -> Search:
        x = self._initial_population()
        vmax = self.max_velocity * (self.upper - self.lower)
        v = self.rng.uniform(-1.0, 1.0, x.shape) * vmax
        fit = yield x
        p_best, p_fit = x.copy(), fit.copy()
        for _ in range(self.iterations):
            r1, r2 = self.rng.random(x.shape), self.rng.random(x.shape)
            v = self.inertia * v + self.cognitive * r1 * (p_best - x) + self.social * r2 * (self.best_x - x)
            v = np.clip(v, -vmax, vmax)
            x = x + v
            outside = (x < self.lower) | (x > self.upper)
            v = np.where(outside, 0.0, v)
            x = self.clip(x)
            fit = yield x
            better = fit < p_fit
            p_best[better], p_fit[better] = x[better], fit[better]
            self._end_iteration()
