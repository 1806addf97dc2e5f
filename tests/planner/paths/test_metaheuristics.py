"""The metaheuristics on analytic functions: the interface, determinism, seeding, and that they optimise."""

from __future__ import annotations

import numpy as np
import pytest

from planner.paths.metaheuristics import ALGORITHMS, make, optimise
from planner.paths.metaheuristics.de import de_trial, distinct_partners


class Analytic:
    """A vectorised test function over a box; counts its evaluations."""

    def __init__(self, kind: str, dim: int = 10) -> None:
        self.kind, self.dim = kind, dim
        half = {"sphere": 100.0, "shifted": 10.0, "rastrigin": 5.12}[kind]
        self.lower, self.upper = np.full(dim, -half), np.full(dim, half)
        self.shift = np.linspace(-3.0, 4.0, dim)
        self.calls = 0
        self.evaluated = 0

    def evaluate(self, pop: np.ndarray) -> np.ndarray:
        self.calls += 1
        self.evaluated += len(pop)
        if self.kind == "sphere":
            return np.asarray((pop**2).sum(axis=1))
        if self.kind == "shifted":
            return np.asarray(((pop - self.shift) ** 2 * np.arange(1, self.dim + 1)).sum(axis=1))
        return np.asarray(10 * self.dim + (pop**2 - 10 * np.cos(2 * np.pi * pop)).sum(axis=1))


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_result_shape_determinism_and_bookkeeping(name: str) -> None:
    f = Analytic("shifted")
    a = optimise(name, f, 20, 15, np.random.default_rng(7))
    b = optimise(name, Analytic("shifted"), 20, 15, np.random.default_rng(7))
    assert a.history.shape == (15,)
    assert np.all(np.diff(a.history) <= 0)  # best-so-far never gets worse
    assert a.best_cost == a.history[-1]
    assert a.evaluations == f.evaluated
    assert a.best_cost == pytest.approx(float(f.evaluate(a.best_x[None])[0]))
    assert np.all((a.best_x >= f.lower) & (a.best_x <= f.upper))
    assert np.array_equal(a.best_x, b.best_x) and np.array_equal(a.history, b.history)
    c = optimise(name, Analytic("shifted"), 20, 15, np.random.default_rng(8))
    assert not np.array_equal(a.best_x, c.best_x)


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
@pytest.mark.parametrize("kind", ["sphere", "shifted"])
def test_improves_far_beyond_random_search(name: str, kind: str) -> None:
    """50 x 50 must beat the best of the random initial population by a wide factor."""
    f = Analytic(kind)
    res = optimise(name, f, 50, 50, np.random.default_rng(1))
    rng = np.random.default_rng(1)
    random_best = f.evaluate(f.lower + rng.random((50, f.dim)) * (f.upper - f.lower)).min()
    assert res.best_cost < 0.05 * random_best


def test_hybrid_beats_plain_de_on_rastrigin() -> None:
    """DE explores, E-WOA refines: at equal iterations the hybrid ends lower than DE (5 seeds)."""
    hybrid = [optimise("de_ewoa", Analytic("rastrigin"), 50, 50, np.random.default_rng(s)).best_cost
              for s in range(5)]
    plain = [optimise("de", Analytic("rastrigin"), 50, 50, np.random.default_rng(s)).best_cost
             for s in range(5)]
    assert np.mean(hybrid) < 0.5 * np.mean(plain)


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_seed_is_kept(name: str) -> None:
    """A seed at the optimum is in the initial population, so the result is at least as good."""
    f = Analytic("shifted")
    res = optimise(name, f, 20, 3, np.random.default_rng(0), seeds=f.shift[None, :])
    assert res.best_cost == 0.0
    assert res.history[0] == 0.0


def test_propose_evaluate_history_interface() -> None:
    f = Analytic("sphere")
    algo = make("de_ewoa", f, 12, 6, np.random.default_rng(2))
    batches = 0
    while not algo.done:
        batch = algo.propose()
        assert batch.shape[1] == f.dim
        with pytest.raises(RuntimeError):
            algo.propose()
        algo.evaluate(f.evaluate(batch))
        batches += 1
    assert len(algo.history) == 6
    assert batches >= 7  # the initial population plus one batch per iteration at least
    with pytest.raises(StopIteration):
        algo.propose()


def test_bad_arguments_are_named() -> None:
    f = Analytic("sphere")
    with pytest.raises(ValueError, match="unknown algorithm 'foo'"):
        optimise("foo", f, 10, 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="population"):
        optimise("de", f, 2, 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="no parameter 'bogus'"):
        optimise("de", f, 10, 5, np.random.default_rng(0), bogus=1.0)
    with pytest.raises(ValueError, match="columns"):
        optimise("de", f, 10, 5, np.random.default_rng(0), seeds=np.zeros((1, 3)))


def test_parameters_override_defaults() -> None:
    algo = make("de_ewoa", Analytic("sphere"), 10, 5, np.random.default_rng(0), scale=0.9, stall_limit=5)
    assert algo.scale == 0.9 and algo.stall_limit == 5  # type: ignore[attr-defined]
    assert isinstance(algo.stall_limit, int)  # type: ignore[attr-defined]


def test_de_partners_are_distinct_and_mutation_is_eq10() -> None:
    rng = np.random.default_rng(0)
    r = distinct_partners(30, 3, rng)
    assert all(len({i, *row}) == 4 for i, row in enumerate(r))
    pop = np.random.default_rng(1).random((30, 4))
    trial = de_trial(pop, 0.5, 1.0, np.random.default_rng(5))  # CR = 1: the trial is the mutant
    r = distinct_partners(30, 3, np.random.default_rng(5))
    assert np.allclose(trial, pop[r[:, 0]] + 0.5 * (pop[r[:, 1]] - pop[r[:, 2]]))


def test_boundary_repair_stays_inside_between_parent_and_bound() -> None:
    algo = make("de_ewoa", Analytic("sphere", dim=3), 10, 5, np.random.default_rng(0))
    parent = np.array([[90.0, -90.0, 0.0]])
    fixed = algo.repair(np.array([[150.0, -300.0, 5.0]]), parent)
    assert 90.0 <= fixed[0, 0] <= 100.0 and -100.0 <= fixed[0, 1] <= -90.0 and fixed[0, 2] == 5.0
