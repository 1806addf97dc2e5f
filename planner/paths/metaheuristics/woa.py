"""The Whale Optimization Algorithm (Mirjalili and Lewis, 2016): encircling (eq. 11), search for prey
around a random whale, and the logarithmic spiral (bubble-net) move."""

from __future__ import annotations

import numpy as np

from planner.paths.metaheuristics.base import FloatArray, Metaheuristic, Search


def whale_move(
    pop: FloatArray, best: FloatArray, a: float, rng: np.random.Generator, spiral_b: float = 1.0,
    explore: bool = True,
) -> FloatArray:
    """One WOA position update of every whale.

    With probability 1/2 a whale encircles: D = |C . X_lead - X|, X' = X_lead - A . D (eq. 11) with
    A = 2a r1 - a and C = 2 r2 elementwise; the leader is the best whale where |A| < 1 and a random
    whale elsewhere (exploration, only if ``explore``). Otherwise it spirals towards the best:
    X' = |X* - X| e^(b l) cos(2 pi l) + X*, l uniform in [-1, 1].
    """
    n, dim = pop.shape
    A = 2.0 * a * rng.random((n, dim)) - a
    C = 2.0 * rng.random((n, dim))
    leader = np.broadcast_to(best, pop.shape)
    if explore:
        other = pop[rng.integers(0, n, n)]
        leader = np.where(np.abs(A) < 1.0, leader, other)
    encircled = leader - A * np.abs(C * leader - pop)
    ell = rng.uniform(-1.0, 1.0, (n, 1))
    spiral = np.abs(best - pop) * np.exp(spiral_b * ell) * np.cos(2.0 * np.pi * ell) + best
    return np.where(rng.random((n, 1)) < 0.5, encircled, spiral)


class WhaleOptimization(Metaheuristic):
    """Standalone WOA: a decreases linearly from 2 to 0; positions are replaced every iteration."""

    name = "woa"
    spiral_b: float = 1.0

    def _search(self) -> Search:
        pop = self._initial_population()
        yield pop
        for t in range(self.iterations):
            a = 2.0 * (1.0 - t / self.iterations)
            pop = self.clip(whale_move(pop, self.best_x, a, self.rng, self.spiral_b))
            yield pop
            self._end_iteration()
