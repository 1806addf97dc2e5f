"""The stage-2 methods (the paper's Table 1 plus ours), registered by name: one source of truth.

A method is a small ``RoutingMethod``: ``assign`` gives every task an owner UAV (or -1), the common
step in ``solve_routes`` routes each UAV's tasks and repairs budgets, ``refine`` improves that
solution locally and ``search`` spends the work budget on it.

* ``cost-greedy``, ``greedy-balance``: the baseline assignments of ``baselines``;
* ``partition-only``: the weighted spatial partition of eq. 16-19;
* ``paper-full`` (alias ``full``): partition, then exchange refinement of eq. 20-21;
* ``default``: the better of paper-full and PyVRP's min-sum routes, then ruin-and-recreate on F,
  within a deterministic work budget.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from planner.fleet.baselines import cost_greedy_owner, greedy_balance_owner
from planner.fleet.embedding import horizontal_positions
from planner.fleet.exchange import exchange_refinement
from planner.fleet.minsum import minsum_pyvrp
from planner.fleet.partition import weighted_partition
from planner.fleet.search import default_time_limit, ruin_and_recreate, work_budget
from planner.fleet.solution import Solution, repair_budgets
from planner.progress import Progress

if TYPE_CHECKING:
    from planner.fleet.instance import FleetArrays
    from planner.paths.travel import FleetProblem
    from planner.settings import FleetSettings

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SolveContext:
    """What every method reads: the instance's arrays, the feasibility mask, eq. 13 weights, the
    settings and the one random stream of the solve (``rng``, seeded once)."""

    instance: FleetProblem
    fa: FleetArrays
    mask: NDArray[np.bool_]
    weights: FloatArray
    settings: FleetSettings
    seed: int
    time_limit: float | None
    progress: Progress
    rng: np.random.Generator = field(compare=False)

    @cached_property
    def positions(self) -> FloatArray:
        """Horizontal task positions (given, or embedded from the times) for the spatial methods."""
        return horizontal_positions(self.instance, self.fa)


class RoutingMethod(Protocol):
    """One stage-2 method: who serves which task, and how the routed solution is refined."""

    name: ClassVar[str]

    def assign(self, ctx: SolveContext) -> NDArray[np.int64]: ...

    def refine(self, ctx: SolveContext, sol: Solution) -> Solution: ...

    def search(self, ctx: SolveContext, sol: Solution) -> Solution: ...


ROUTING_METHODS: dict[str, RoutingMethod] = {}
ALIASES = {"full": "paper-full", "greedy_balance": "greedy-balance", "cost_greedy": "cost-greedy"}


def register(cls: type[RoutingMethod]) -> type[RoutingMethod]:
    """Class decorator: make the method available under its ``name``."""
    ROUTING_METHODS[cls.name] = cls()
    return cls


def routing_method_names() -> tuple[str, ...]:
    """The registered stage-2 methods, in Table 1's order (baselines first, ``default`` last)."""
    return tuple(ROUTING_METHODS)


def routing_method(method: str) -> RoutingMethod:
    """The method named ``method`` (or an alias); ``ValueError`` naming the choices otherwise."""
    found = ROUTING_METHODS.get(ALIASES.get(method, method))
    if found is None:
        raise ValueError(f"method: unknown method {method!r} (choose from {', '.join(ROUTING_METHODS)}, full)")
    return found


@register
class CostGreedy:
    """Each task to the UAV that serves it cheapest (Table 1 baseline)."""

    name: ClassVar[str] = "cost-greedy"

    def assign(self, ctx: SolveContext) -> NDArray[np.int64]:
        return cost_greedy_owner(ctx.weights, ctx.mask)

    def refine(self, ctx: SolveContext, sol: Solution) -> Solution:
        return sol

    def search(self, ctx: SolveContext, sol: Solution) -> Solution:
        return sol


@register
class GreedyBalance(CostGreedy):
    """Each task to the least loaded UAV that can serve it (Table 1 baseline)."""

    name: ClassVar[str] = "greedy-balance"

    def assign(self, ctx: SolveContext) -> NDArray[np.int64]:
        return greedy_balance_owner(ctx.weights, ctx.mask)


@register
class PartitionOnly(CostGreedy):
    """The weighted spatial partition of eq. 16-19."""

    name: ClassVar[str] = "partition-only"

    def assign(self, ctx: SolveContext) -> NDArray[np.int64]:
        s = ctx.settings
        return weighted_partition(
            ctx.fa,
            ctx.positions,
            ctx.weights,
            ctx.mask,
            eta0=s.eta0,
            gamma=s.gamma,
            max_iterations=s.partition_iterations,
            tolerance=s.imbalance_tolerance,
            rng=ctx.rng,
        ).owner


@register
class PaperFull(PartitionOnly):
    """The paper's full stage 2: partition, then exchange refinement of eq. 20-21."""

    name: ClassVar[str] = "paper-full"

    def refine(self, ctx: SolveContext, sol: Solution) -> Solution:
        exchange_refinement(ctx.fa, sol, ctx.positions, ctx.mask)
        return sol


@register
class Default(PaperFull):
    """Paper-full, then the better of it and PyVRP's min-sum routes, then ruin-and-recreate on F."""

    name: ClassVar[str] = "default"

    def search(self, ctx: SolveContext, sol: Solution) -> Solution:
        fa = ctx.fa
        limit = ctx.time_limit if ctx.time_limit is not None else ctx.settings.time_limit
        budget = work_budget(fa, limit if limit is not None else default_time_limit(fa.n_tasks))
        if budget.pyvrp_iterations > 0 and fa.n_tasks > 1:
            core = minsum_pyvrp(fa, ctx.mask, budget.pyvrp_iterations, ctx.seed, optional=bool(sol.unassigned))
            repair_budgets(fa, core, fa.beta, ctx.mask)
            if core.key(fa.beta) < sol.key(fa.beta):
                sol = core
        return ruin_and_recreate(fa, sol, ctx.positions, ctx.mask, ctx.rng, budget.search_iterations, ctx.progress)
