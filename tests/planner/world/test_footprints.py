"""The vectorised footprints agree with shapely polygon by polygon, and World reads the ones it is given."""

from __future__ import annotations

import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LinearRing, Polygon

from planner.model import Bounds, BoxObstacle, CylinderObstacle, PrismObstacle
from planner.world.footprints import prism_footprints
from planner.world.world import World

_coord = st.integers(-20, 20).map(float)
_ring = st.lists(st.tuples(_coord, _coord), min_size=3, max_size=8)


@settings(max_examples=60, deadline=None)
@given(st.lists(_ring, min_size=1, max_size=6))
def test_footprints_match_shapely_one_by_one(rings: list[list[tuple[float, float]]]) -> None:
    obstacles = [
        *(PrismObstacle(polygon=r, z_max=10.0) for r in rings),
        CylinderObstacle(center=(0.0, 0.0), radius=1.0, z_max=5.0),
    ]
    prints = prism_footprints(obstacles)
    assert len(prints) == len(obstacles)
    assert not prints.is_prism(len(rings)) and prints.oriented[len(rings)] is None
    for k, r in enumerate(rings):
        poly = Polygon(r)
        flat = len(set(r)) < 3 or poly.convex_hull.area < 1e-6
        simple = LinearRing(r).is_simple
        assert prints.crossing(k) == (not flat and not simple)
        assert prints.degenerate(k) == ((flat or simple) and (flat or poly.area < 1e-6))
        valid = poly.is_valid and poly.area > 0.0
        assert bool(prints.valid[k]) == valid
        if valid:
            assert prints.oriented[k].equals(shapely.orient_polygons(poly))
            assert prints.oriented[k].exterior.is_ccw


def test_world_takes_the_footprints_it_is_given_and_refuses_a_bad_one() -> None:
    bounds = Bounds(min=(-50.0, -50.0, 0.0), max=(50.0, 50.0, 50.0))
    square = PrismObstacle(polygon=[(0.0, 0.0), (0.0, 4.0), (4.0, 4.0), (4.0, 0.0)], z_max=10.0)  # clockwise
    box = BoxObstacle(min=(10.0, 10.0, 0.0), max=(12.0, 12.0, 5.0))
    obstacles = [box, square]
    prints = prism_footprints(obstacles)
    world = World.from_geometry(bounds, 1.0, obstacles, prints)
    assert world.solids[1].footprint is prints.oriented[1]
    assert world.clearance([[2.0, 2.0, 5.0]])[0] < 0 < world.clearance([[6.0, 2.0, 5.0]])[0]
    with pytest.raises(ValueError, match="footprints for"):
        World.from_geometry(bounds, 1.0, obstacles, prints.take([1]))
    bowtie = PrismObstacle(polygon=[(0.0, 0.0), (4.0, 4.0), (4.0, 0.0), (0.0, 4.0)], z_max=10.0)
    with pytest.raises(ValueError, match=r"obstacles\[1\]\.polygon"):
        World.from_geometry(bounds, 1.0, [box, bowtie])
