"""Fixtures of the hand-made scene (see scene.py)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner.model import FleetInstance, Mission, ObjectiveValue, Routes
from planner.paths.travel import FleetProblem
from planner.paths.types import PairwisePaths
from planner.world.world import World
from tests.planner.smoothing.scene import MISSION, certified_path, path_length


@pytest.fixture(scope="session")
def mission() -> Mission:
    return Mission.model_validate(MISSION)


@pytest.fixture(scope="session")
def world(mission: Mission) -> World:
    return World.from_mission(mission)


@pytest.fixture(scope="session")
def pairwise(mission: Mission, world: World) -> PairwisePaths:
    nodes = np.asarray(mission.node_positions(), dtype=np.float64)
    n1 = len(nodes)
    paths = {}
    for p, q in itertools.permutations(range(n1), 2):
        paths[("c0", p, q)] = certified_path(world, nodes[p], nodes[q], mission.safety_margin)
    cost = [[[(path_length(paths[("c0", p, q)]) / uav.max_speed if p != q else 0.0) for q in range(n1)]
             for p in range(n1)] for uav in mission.fleet]
    service = [0.0, *(t.service_time for t in mission.tasks)]
    inst = FleetInstance(n_tasks=n1 - 1, n_uavs=len(mission.fleet), service_time=service,
                         budget=[u.endurance for u in mission.fleet], cost=cost)
    problem = FleetProblem.from_instance(inst)
    return PairwisePaths(problem=problem, geometry_class=["c0"] * len(mission.fleet), paths=paths)


@pytest.fixture(scope="session")
def routes() -> Routes:
    return Routes(routes=[[0, 1, 2, 0], [0, 4, 3, 0], [0, 0]],
                  objective=ObjectiveValue(F=0.0, makespan=0.0, total_cost=0.0, imbalance_cv=0.0))
