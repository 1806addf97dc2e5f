"""The one interface every metaheuristic shares: ask/tell as ``propose`` / ``evaluate`` / ``history``.

An algorithm proposes a batch of candidates, the caller evaluates the whole batch in one vectorised
call of the cost (eq. 8) and tells the costs back. Each algorithm writes its search as a generator
(``_search``) that yields candidate batches and receives their costs, so it reads top to bottom like
the textbook loop while the cost stays outside. Everything random comes from the one ``rng``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Generator
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Search = Generator[FloatArray, FloatArray, None]
"""A search yields candidate batches (k, dim) and is sent their costs (k,)."""


class Problem(Protocol):
    """What a metaheuristic needs of a cost: a search box and a vectorised evaluation."""

    @property
    def dim(self) -> int: ...

    @property
    def lower(self) -> FloatArray: ...

    @property
    def upper(self) -> FloatArray: ...

    def evaluate(self, pop: FloatArray) -> FloatArray: ...


@dataclass(frozen=True)
class OptimiseResult:
    """The best candidate found, its cost, the best cost after each iteration and the evaluations used."""

    best_x: FloatArray
    best_cost: float
    history: FloatArray
    evaluations: int


class Metaheuristic(ABC):
    """Base of all algorithms: owns the population bookkeeping, the best-so-far and the history.

    ``seeds`` (k, dim) replace the first k members of the random initial population (clipped into the
    box); this is how roadmap paths seed the search.
    Algorithm parameters are class attributes with their defaults; pass ``name=value`` to override.
    """

    name: ClassVar[str]

    def __init__(
        self,
        lower: FloatArray,
        upper: FloatArray,
        population: int,
        iterations: int,
        rng: np.random.Generator,
        seeds: FloatArray | None = None,
        **params: float,
    ) -> None:
        for key, value in params.items():  # algorithm parameters are the class's annotated defaults
            if key.startswith("_") or not isinstance(getattr(type(self), key, None), int | float):
                raise ValueError(f"{self.name} has no parameter {key!r}")
            setattr(self, key, type(getattr(type(self), key))(value))
        if population < 4:
            raise ValueError(f"population must be at least 4 (got {population})")
        if iterations < 1:
            raise ValueError(f"iterations must be at least 1 (got {iterations})")
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        if self.lower.shape != self.upper.shape or self.lower.ndim != 1:
            raise ValueError("lower and upper must be 1-D arrays of the same length")
        if not np.all(self.upper >= self.lower):
            raise ValueError("upper must be >= lower in every dimension")
        self.dim = int(self.lower.size)
        self.population = population
        self.iterations = iterations
        self.rng = rng
        self.seeds = None if seeds is None else np.atleast_2d(np.asarray(seeds, dtype=np.float64))
        if self.seeds is not None and self.seeds.shape[1] != self.dim:
            raise ValueError(f"seeds must have {self.dim} columns (got {self.seeds.shape[1]})")
        self.best_x: FloatArray = np.full(self.dim, np.nan)
        self.best_cost = float("inf")
        self.evaluations = 0
        self._history: list[float] = []
        self._search_steps: Search = self._search()
        self._pending: FloatArray | None = None
        self._next_batch: FloatArray | None = None
        self._done = False

    # -- the interface -------------------------------------------------------------------------
    def propose(self) -> FloatArray:
        """The next batch of candidates (k, dim) to evaluate; raises StopIteration when finished."""
        if self._pending is not None:
            raise RuntimeError("evaluate() the last proposal before proposing again")
        if self._done:
            raise StopIteration
        if self._next_batch is None:  # the generator starts on the first proposal
            self._next_batch = next(self._search_steps)
        self._pending = self._next_batch
        return self._pending

    def evaluate(self, costs: FloatArray) -> None:
        """Tell the costs (k,) of the last proposal."""
        if self._pending is None:
            raise RuntimeError("evaluate() called without a pending proposal")
        costs = np.asarray(costs, dtype=np.float64)
        if costs.shape != (self._pending.shape[0],):
            raise ValueError(f"expected {self._pending.shape[0]} costs, got shape {costs.shape}")
        self.evaluations += costs.size
        k = int(np.argmin(costs))
        if costs[k] < self.best_cost:
            self.best_cost = float(costs[k])
            self.best_x = self._pending[k].copy()
        self._pending = None
        try:
            self._next_batch = self._search_steps.send(costs)
        except StopIteration:
            self._done = True

    @property
    def history(self) -> FloatArray:
        """Best cost so far after each completed iteration (the convergence curve of Fig. 3)."""
        return np.asarray(self._history, dtype=np.float64)

    @property
    def done(self) -> bool:
        return self._done

    def run(self, problem: Problem) -> OptimiseResult:
        """Drive the search to the end on ``problem`` (one vectorised evaluation per batch)."""
        while not self._done:
            batch = self.propose()
            self.evaluate(problem.evaluate(batch))
        return OptimiseResult(self.best_x.copy(), self.best_cost, self.history, self.evaluations)

    # -- for subclasses ------------------------------------------------------------------------
    @abstractmethod
    def _search(self) -> Search:
        """The algorithm: yield batches, receive costs, call ``_end_iteration`` once per iteration."""

    def _end_iteration(self) -> None:
        self._history.append(self.best_cost)

    def _initial_population(self) -> FloatArray:
        """Uniform in the box, with the seeds (clipped) in the first rows."""
        pop = self.lower + self.rng.random((self.population, self.dim)) * (self.upper - self.lower)
        if self.seeds is not None:
            k = min(len(self.seeds), self.population)
            pop[:k] = self.clip(self.seeds[:k])
        return pop

    def clip(self, x: FloatArray) -> FloatArray:
        return np.clip(x, self.lower, self.upper)

    def repair(self, x: FloatArray, parent: FloatArray) -> FloatArray:
        """Boundary repair: an out-of-box coordinate moves to a random point between its parent and the
        violated bound, so it keeps the parent's information instead of sticking to the wall."""
        u = self.rng.random(x.shape)
        low, high = x < self.lower, x > self.upper
        x = np.where(low, parent + u * (self.lower - parent), x)
        x = np.where(high, parent + u * (self.upper - parent), x)
        return self.clip(x)

    def uniform(self, shape: tuple[int, ...]) -> FloatArray:
        return self.lower + self.rng.random(shape) * (self.upper - self.lower)
