"""Stage-1 metaheuristics behind one interface, and ``optimise`` to run one by name.

``de_ewoa`` is the paper's hybrid; ``de``, ``woa``, ``pso``, ``sos`` and ``gwo`` are the standalone
algorithms it is compared with in Fig. 3. All minimise the same vectorised cost (eq. 8).
"""

from __future__ import annotations

import numpy as np

from planner.paths.metaheuristics.base import FloatArray, Metaheuristic, OptimiseResult, Problem
from planner.paths.metaheuristics.de import DifferentialEvolution
from planner.paths.metaheuristics.de_ewoa import DeEwoa
from planner.paths.metaheuristics.gwo import GreyWolf
from planner.paths.metaheuristics.pso import ParticleSwarm
from planner.paths.metaheuristics.sos import SymbioticOrganisms
from planner.paths.metaheuristics.woa import WhaleOptimization

ALGORITHMS: dict[str, type[Metaheuristic]] = {
    cls.name: cls
    for cls in (DeEwoa, DifferentialEvolution, WhaleOptimization, ParticleSwarm, SymbioticOrganisms, GreyWolf)
}


def make(
    algorithm: str,
    cost: Problem,
    population: int,
    iterations: int,
    rng: np.random.Generator,
    seeds: FloatArray | None = None,
    **params: float,
) -> Metaheuristic:
    """An algorithm instance over ``cost``'s search box, ready for propose / evaluate."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; choose one of {', '.join(ALGORITHMS)}")
    return ALGORITHMS[algorithm](cost.lower, cost.upper, population, iterations, rng, seeds, **params)


def optimise(algorithm: str, cost: Problem, population: int, iterations: int, rng: np.random.Generator,
             seeds: FloatArray | None = None, **params: float) -> OptimiseResult:
    """Minimise ``cost`` with ``algorithm`` (arguments as ``make``); deterministic for a given ``rng`` state."""
    return make(algorithm, cost, population, iterations, rng, seeds, **params).run(cost)


__all__ = ["ALGORITHMS", "Metaheuristic", "OptimiseResult", "Problem", "make", "optimise"]
