"""The stage-1 matrix builder: certified paths, per-UAV directed times, forbidden pairs, reuse, Dask."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from planner.context import PlanContext
from planner.model import Mission, PathsFile
from planner.parallel import SerialExecutor
from planner.paths.matrix import build_pairwise_paths, geometry_classes, to_paths_file
from planner.paths.motion import travel_time
from planner.paths.pathdb import MemoryPathStore
from planner.scenarios import generate
from planner.settings import PathSettings
from planner.world import World
from planner.world.certify import certify, certify_many

COURTYARD = [  # four walls to the ceiling around (200, 200): nothing gets in or out
    {"kind": "box", "min": [150, 150, 0], "max": [250, 160, 100]},
    {"kind": "box", "min": [150, 240, 0], "max": [250, 250, 100]},
    {"kind": "box", "min": [150, 150, 0], "max": [160, 250, 100]},
    {"kind": "box", "min": [240, 150, 0], "max": [250, 250, 100]},
]


def small_mission(tasks: list[list[float]], obstacles: list[dict[str, Any]], **extra: Any) -> Mission:
    uav = {
        "max_speed": 10,
        "max_accel": 3,
        "max_climb_rate": 3,
        "max_descent_rate": 1.5,
        "max_curvature": 0.2,
        "endurance": 2000,
    }
    return Mission.model_validate(
        {
            "origin": {"lat": 47.397742, "lon": 8.545594, "alt": 488.0},
            "bounds": {"min": [0, 0, 0], "max": [400, 400, 100]},
            "safety_margin": 5.0,
            "depot": {"position": [20, 20, 0]},
            "tasks": [{"id": f"t{i + 1}", "position": p, "service_time": 3.0} for i, p in enumerate(tasks)],
            "obstacles": obstacles,
            "fleet": [{"id": "a", **uav}, {"id": "b", **uav, "max_speed": 6, "ceiling": 60.0}],
            **extra,
        }
    )


@pytest.fixture(scope="module")
def demo() -> tuple[Mission, Any]:
    m = generate("demo", 1)
    return m, build_pairwise_paths(m, PathSettings(), context=PlanContext(executor=SerialExecutor()))


def test_every_path_is_certified_and_every_ordered_pair_present(demo: tuple[Mission, Any]) -> None:
    m, pw = demo
    world = World.from_mission(m)
    n = len(m.tasks) + 1
    classes = {c.name: c for c in geometry_classes(m)}
    for name, gc in classes.items():
        for p in range(n):
            for q in range(n):
                if p == q:
                    continue
                line = pw.paths[(name, p, q)]
                assert np.allclose(line[0], m.node_positions()[p]) and np.allclose(line[-1], m.node_positions()[q])
                assert np.array_equal(line, pw.paths[(name, q, p)][::-1])
        certs = certify_many(world,
            [pw.paths[(name, p, q)] for p in range(n) for q in range(n) if p != q], gc.margin, gc.ceiling
        )
        assert all(c.ok for c in certs)
        # extra clearance is kept above the margin wherever the endpoints allow it
        assert min(c.min_clearance for c in certs) >= gc.margin + PathSettings().extra_clearance - 0.02


def test_instance_is_per_uav_directed_travel_time(demo: tuple[Mission, Any]) -> None:
    m, pw = demo
    inst = pw.instance
    n = len(m.tasks) + 1
    assert inst.n_tasks == len(m.tasks) and inst.n_uavs == len(m.fleet)
    assert inst.nodes == m.node_ids() and inst.uavs == [u.id for u in m.fleet]
    assert inst.positions is not None and len(inst.positions) == n
    assert inst.service_time == [0.0, *(t.service_time for t in m.tasks)]
    for u, uav in enumerate(m.fleet):
        cls = pw.geometry_class[u]
        for p, q in [(0, 1), (1, 0), (2, 3)]:
            assert inst.cost[u][p][q] == pytest.approx(travel_time(pw.paths[(cls, p, q)], uav))
        assert all(inst.cost[u][i][i] == 0.0 for i in range(n))
    # Climbing and descending rates differ, so the matrix is asymmetric (eq. 7).
    c = np.array(inst.cost[0], dtype=float)
    assert np.abs(c - c.T).max() > 0.5


def test_forbidden_pairs_keep_their_reason_and_ceilings_make_classes() -> None:
    m = small_mission([[80, 300, 30], [200, 200, 50], [330, 60, 80]], COURTYARD)
    s = PathSettings(population=8, iterations=4)  # the metaheuristic fallback for the enclosed task
    pw = build_pairwise_paths(m, s, context=PlanContext(executor=SerialExecutor()))
    inst = pw.instance
    assert pw.geometry_class[0] != pw.geometry_class[1]  # uav b has a 60 m ceiling
    # t2 (node 2) is enclosed: every transition to or from it is forbidden, for both UAVs.
    for u in range(2):
        for other in (0, 1, 3):
            assert inst.cost[u][2][other] is None and inst.cost[u][other][2] is None
    assert inst.reasons is not None and "t2->depot" in inst.reasons
    # t3 flies at 80 m, above uav b's ceiling: forbidden for b only, with the reason.
    assert inst.cost[0][0][3] is not None and inst.cost[1][0][3] is None
    assert any("ceiling" in why for key, why in pw.reasons.items() if key[0] == pw.geometry_class[1])
    under = [line for (c, _, _), line in pw.paths.items() if c == pw.geometry_class[1]]
    assert under and max(line[:, 2].max() for line in under) <= 60.0 + 1e-9


def test_a_second_run_reuses_every_path_and_new_tasks_plan_only_new_pairs() -> None:
    base = generate("demo", 2)
    store = MemoryPathStore()
    first = build_pairwise_paths(base, PathSettings(), context=PlanContext(store=store, executor=SerialExecutor()))
    n = len(base.tasks) + 1
    assert len(store.items) == n * (n - 1) // 2
    again = build_pairwise_paths(base, PathSettings(), context=PlanContext(store=store, executor=SerialExecutor()))
    assert again.instance.cost == first.instance.cost
    assert again.timings["refinement"] == 0.0 and again.timings["roadmap"] == 0.0
    before = dict(store.items)
    data = base.model_dump(by_alias=True)
    world = World.from_mission(base)
    grid = np.array([[x, y, 60.0] for x in range(100, 1000, 50) for y in range(100, 1000, 50)], dtype=float)
    free = grid[world.clearance(grid) > 15.0][0]
    data["tasks"].append({"id": "extra", "position": free.tolist(), "service_time": 0.0})
    bigger = Mission.model_validate(data)
    grown = build_pairwise_paths(bigger, PathSettings(), context=PlanContext(store=store, executor=SerialExecutor()))
    assert len(store.items) == (n + 1) * n // 2  # exactly the n new pairs were planned
    assert all(store.items[k] is v for k, v in before.items())  # old entries untouched
    cls = grown.geometry_class[0]
    for (c, p, q), line in first.paths.items():
        assert np.array_equal(grown.paths[(c, p, q)], line)
    assert (cls, n, 0) in grown.paths


def test_paper_engine_runs_the_metaheuristic_and_is_certified() -> None:
    m = small_mission([[380, 380, 20]], [{"kind": "box", "min": [100, 100, 0], "max": [300, 300, 100]}])
    s = PathSettings(engine="paper", population=12, iterations=10)
    pw = build_pairwise_paths(m, s, context=PlanContext(executor=SerialExecutor()))
    cls = pw.geometry_class[0]
    line = pw.paths.get((cls, 0, 1))
    if line is None:  # a tiny budget may fail; then it must say why
        assert "found no feasible path" in pw.reasons[(cls, 0, 1)]
    else:
        assert len(line) == s.waypoints + 2
        assert certify(World.from_mission(m), line, 5.0, 100.0).ok


def test_paths_file_of_the_contract(demo: tuple[Mission, Any]) -> None:
    m, pw = demo
    pf = to_paths_file(pw, m)
    again = PathsFile.model_validate_json(pf.model_dump_json(by_alias=True))
    n = len(m.tasks) + 1
    assert len(again.paths) == len(set(pw.geometry_class)) * n * (n - 1)
    rec = next(r for r in again.paths if r.from_ == "depot" and r.to == m.tasks[0].id)
    assert rec.waypoints[0] == tuple(m.depot.position)
    assert rec.length == pytest.approx(float(np.linalg.norm(np.diff(np.array(rec.waypoints), axis=0), axis=1).sum()))


def test_dask_local_cluster_gives_the_same_matrices(demo: tuple[Mission, Any]) -> None:
    distributed = pytest.importorskip("distributed")
    from planner.parallel import DaskExecutor

    m, serial = demo
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        ex = DaskExecutor(cl.scheduler_address)
        try:
            pw = build_pairwise_paths(m, PathSettings(), context=PlanContext(executor=ex))
        finally:
            ex.client.close()
    assert pw.instance.cost == serial.instance.cost


def test_progress_reaches_the_total() -> None:
    m = small_mission([[80, 300, 30], [330, 60, 40]], [])
    seen: list[tuple[str, int, int]] = []
    build_pairwise_paths(
        m, PathSettings(), lambda s, d, t: seen.append((s, d, t)), PlanContext(executor=SerialExecutor())
    )
    assert seen[-1][1] == seen[-1][2] > 0 and all(s == "stage1" for s, _, _ in seen)


def test_candidate_pairs_dense_below_the_threshold_and_granular_above() -> None:
    from planner.paths.matrix import DENSE_BELOW, candidate_pairs

    rng = np.random.default_rng(3)
    small = rng.uniform(0, 1000, (DENSE_BELOW, 3))  # depot + DENSE_BELOW - 1 tasks: every pair
    iu, ju = candidate_pairs(small, None)
    assert len(iu) == DENSE_BELOW * (DENSE_BELOW - 1) // 2
    pts = rng.uniform(0, 1000, (401, 3))
    iu, ju = candidate_pairs(pts, 5)
    assert np.all(iu < ju)
    pairs = set(zip(iu.tolist(), ju.tolist(), strict=True))
    assert all((0, j) in pairs for j in range(1, 401))  # the depot with every task
    d = np.linalg.norm(pts[1:, None] - pts[None, 1:], axis=2)
    np.fill_diagonal(d, np.inf)
    for i in range(1, 401):
        for j in np.argsort(d[i - 1])[:5] + 1:  # each task with its 5 nearest, either way round
            assert (min(i, j), max(i, j)) in pairs
    assert len(pairs) <= 400 + 400 * 5


def test_granular_pairs_outside_the_neighbourhood_are_forbidden_and_the_rest_certified() -> None:
    m = generate("paper-60-6", 1)
    dense = build_pairwise_paths(m, PathSettings(), context=PlanContext(executor=SerialExecutor()))
    pw = build_pairwise_paths(m, PathSettings(granular_neighbours=8), context=PlanContext(executor=SerialExecutor()))
    t, d = pw.problem.times.times, dense.problem.times.times
    planned = ~np.isnan(t)
    assert planned[:, 0, :].all() and planned[:, :, 0].all()
    assert planned.sum() < 0.4 * planned.size
    # A planned pair has the dense build's time (same engine, same seeds): only the choice of pairs differs.
    np.testing.assert_allclose(t[planned], d[planned], rtol=1e-9)
    world = World.from_mission(m)
    classes = {gc.name: gc for gc in geometry_classes(m)}
    for (name, _, _), line in list(pw.paths.items())[::7]:
        assert certify(world, line, classes[name].margin, classes[name].ceiling).ok
