"""The paper's hybrid DE + E-WOA (section 3.2): DE explores, then an Enhanced WOA exploits.

Phase 1, the first ``de_fraction`` of the iterations: DE/rand/1/bin generations (mutation of eq. 10,
binomial crossover, greedy selection) to find good corridors. Phase 2, the rest: E-WOA on the DE
population. Each E-WOA iteration moves every whale by the encircling update of eq. 11 (towards the
best, |A| <= a <= 1 so it exploits) or the spiral move, with

- boundary repair: an out-of-box coordinate lands between its parent and the violated bound;
- greedy selection, so refinement never loses what DE found;
- quasi-oppositional learning: with probability ``qol_rate`` every whale's quasi-opposite, a random
  point between the centre of opposition and the whale mirrored through it, is evaluated and the best
  P of whales and mirrors survive. The centre is the origin of the search coordinates when the box
  holds it, else the box centre; PathCost measures waypoints from the straight start-goal path, so
  there the mirror is the detour on the other side of that line (the "mirrored alternative");
- adaptive diversification: after ``stall_limit`` iterations without improvement the worst
  ``diversify_fraction`` of whales are re-drawn around the best with a spread that doubles on each
  consecutive stagnation (reset on improvement).
"""

from __future__ import annotations

import numpy as np

from planner.paths.metaheuristics.base import FloatArray, Metaheuristic, Search
from planner.paths.metaheuristics.de import de_trial
from planner.paths.metaheuristics.woa import whale_move


class DeEwoa(Metaheuristic):
    """The hybrid of the paper, the default engine of stage 1."""

    name = "de_ewoa"
    de_fraction: float = 0.2  # share of the iterations spent in DE (tuned, docs/stage1-cost.md)
    scale: float = 0.8  # F of eq. 10
    crossover: float = 0.9  # CR
    a_start: float = 1.0  # a falls linearly from a_start to 0 over the E-WOA phase
    spiral_b: float = 1.0
    qol_rate: float = 1.0
    stall_limit: int = 3
    diversify_fraction: float = 0.3
    diversify_sigma: float = 0.02  # initial spread, share of the box width
    improvement_tol: float = 1e-2  # relative improvement of the best per iteration that counts as progress

    def _search(self) -> Search:
        pop = self._initial_population()
        fit = yield pop
        n_de = min(self.iterations, max(0, round(self.de_fraction * self.iterations)))
        for _ in range(n_de):
            trial = self.repair(de_trial(pop, self.scale, self.crossover, self.rng), pop)
            trial_fit = yield trial
            better = trial_fit <= fit
            pop[better], fit[better] = trial[better], trial_fit[better]
            self._end_iteration()

        n_woa = self.iterations - n_de
        width = self.upper - self.lower
        stall, sigma, last_best = 0, self.diversify_sigma, self.best_cost
        for t in range(n_woa):
            a = self.a_start * (1.0 - t / n_woa)
            moved = whale_move(pop, self.best_x, a, self.rng, self.spiral_b, explore=False)
            moved = self.repair(moved, pop)
            moved_fit = yield moved
            better = moved_fit <= fit
            pop[better], fit[better] = moved[better], moved_fit[better]

            if self.rng.random() < self.qol_rate:
                mirror = self._quasi_opposite(pop)
                mirror_fit = yield mirror
                pop, fit = self._survivors(np.vstack([pop, mirror]), np.concatenate([fit, mirror_fit]))

            if self.best_cost < last_best - self.improvement_tol * max(1.0, abs(last_best)):
                stall, sigma, last_best = 0, self.diversify_sigma, self.best_cost
            else:
                stall += 1
            if stall >= self.stall_limit and t < n_woa - 1:
                k = max(1, round(self.diversify_fraction * self.population))
                worst = np.argsort(fit, kind="stable")[-k:]
                fresh = self.clip(self.best_x + self.rng.normal(0.0, 1.0, (k, self.dim)) * sigma * width)
                fresh_fit = yield fresh
                pop[worst], fit[worst] = fresh, fresh_fit
                stall, sigma = 0, min(2.0 * sigma, 0.5)
            self._end_iteration()

    def _quasi_opposite(self, pop: FloatArray) -> FloatArray:
        """Quasi-opposite points: uniform between the centre of opposition and the mirrored whale."""
        holds_origin = bool(np.all(self.lower <= 0.0) and np.all(self.upper >= 0.0))
        centre = np.zeros(self.dim) if holds_origin else 0.5 * (self.lower + self.upper)
        mirrored = 2.0 * centre - pop
        return self.clip(centre + self.rng.random(pop.shape) * (mirrored - centre))

    def _survivors(self, pop: FloatArray, fit: FloatArray) -> tuple[FloatArray, FloatArray]:
        keep = np.argsort(fit, kind="stable")[: self.population]
        return pop[keep], fit[keep]
