"""The presets past the paper's sizes: the same city-block world on a larger square, same density."""

from __future__ import annotations

import numpy as np

from planner.scenarios import PRESETS, generate, preset_of
from planner.world import World


def test_paper_1000_100_keeps_the_pitch_and_density_of_paper_240_24() -> None:
    small, big = generate("paper-240-24", 1), generate("paper-1000-100", 1)
    assert (len(big.tasks), len(big.fleet)) == (1000, 100)
    area = [(m.bounds.max[0] - m.bounds.min[0]) * (m.bounds.max[1] - m.bounds.min[1]) for m in (small, big)]
    density = [len(m.tasks) / a for m, a in zip((small, big), area, strict=True)]
    assert 0.9 < density[1] / density[0] < 1.15
    p = PRESETS["paper-1000-100"]
    assert abs(p.size / p.blocks - 1000.0 / 7) < 1e-9
    world = World.from_mission(big)
    pos = np.asarray(big.node_positions())
    assert world.inside_bounds(pos).all()
    assert float(world.clearance(pos).min()) >= big.safety_margin  # every node is reachable at the margin
    assert generate("paper-1000-100", 1) == big  # deterministic for a seed


def test_paper_2000_200_is_a_named_preset_on_a_larger_square() -> None:
    p = preset_of("paper-2000-200")
    assert (p.n_tasks, p.n_uavs, p.blocks) == (2000, 200, 20) and p.size > 2800
    assert preset_of("paper-480-48").size == 1000.0  # the scaling study's sizes keep the paper's square
