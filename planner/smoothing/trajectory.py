"""A UAV's timed route: take-off after its departure delay, legs, holds at tasks, landing.

Evaluates position, velocity and acceleration at any times (vectorised), samples the contract
``Trajectory`` every ``dt`` plus the exact node arrival / departure times, and says when the UAV is
airborne (between take-off and landing; on the ground at the depot it is exempt from separation).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.model import Trajectory
from planner.smoothing.timescale import LegProfile

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TimedRoute:
    """Legs with their profiles and the hold after each leg (service time, 0 when flown through)."""

    profiles: Sequence[LegProfile]
    holds: Sequence[float]
    delay: float = 0.0

    @property
    def starts(self) -> FloatArray:
        """Leg start times from take-off."""
        t, out = 0.0, []
        for p, h in zip(self.profiles, self.holds, strict=True):
            out.append(t)
            t += p.duration + h
        return np.asarray(out)

    @property
    def duration(self) -> float:
        """Take-off to landing: flight plus holds (the last hold, at the depot, is 0)."""
        return float(sum(p.duration for p in self.profiles) + sum(self.holds[:-1]))

    @property
    def end(self) -> float:
        return self.delay + self.duration

    def leg_times(self) -> list[float]:
        return [p.duration for p in self.profiles]

    def with_delay(self, delay: float) -> TimedRoute:
        return TimedRoute(self.profiles, self.holds, delay)

    def events(self) -> FloatArray:
        """Absolute times of take-off, every node arrival and departure, and landing."""
        ev = [self.delay]
        for start, p, h in zip(self.starts, self.profiles, self.holds, strict=True):
            ev += [self.delay + start + p.duration, self.delay + start + p.duration + h]
        return np.unique(np.asarray(ev))

    def airborne(self, t: FloatArray) -> NDArray[np.bool_]:
        out: NDArray[np.bool_] = (t >= self.delay) & (t <= self.end)
        return out

    def state(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration (each (n, 3)) at absolute times t."""
        t = np.asarray(t, dtype=np.float64)
        local = t - self.delay
        pos = np.empty((len(t), 3))
        vel = np.zeros((len(t), 3))
        acc = np.zeros((len(t), 3))
        first = self.profiles[0].curve.start
        pos[:] = first
        starts = self.starts
        which = np.clip(np.searchsorted(starts, local, side="right") - 1, 0, len(starts) - 1)
        for j, prof in enumerate(self.profiles):
            sel = np.flatnonzero(which == j)
            if len(sel) == 0:
                continue
            tau = local[sel] - starts[j]
            flying = (tau >= 0.0) & (tau <= prof.duration)
            holding = tau > prof.duration
            s, v, a = prof.state(tau)
            xi = prof.curve.xi_of_s(s)
            pts = prof.curve.points(xi)
            tan = prof.curve.tangent(xi)
            kvec = prof.curve.curvature_vector(xi) if prof.curve.degree > 1 else np.zeros_like(pts)
            f = sel[flying]
            pos[f] = pts[flying]
            vel[f] = v[flying, None] * tan[flying]
            acc[f] = a[flying, None] * tan[flying] + (v[flying] ** 2)[:, None] * kvec[flying]
            pos[sel[holding]] = prof.curve.end
        pos[local < 0] = first
        pos[local > self.duration] = self.profiles[-1].curve.end
        return pos, vel, acc

    def sample_times(self, dt: float) -> FloatArray:
        """Every dt from take-off, plus each event time (so every task is hit exactly)."""
        grid = self.delay + np.arange(0.0, self.duration + 1e-9, dt)
        t = np.unique(np.concatenate([grid, self.events()]))
        keep = np.concatenate([[True], np.diff(t) > 1e-6])
        out: FloatArray = t[keep]
        return out

    def sample(self, dt: float) -> Trajectory:
        t = self.sample_times(dt)
        pos, vel, acc = self.state(t)
        return Trajectory(
            t=[float(x) for x in t],
            position=[(float(a), float(b), float(c)) for a, b, c in pos],
            velocity=[(float(a), float(b), float(c)) for a, b, c in vel],
            acceleration=[(float(a), float(b), float(c)) for a, b, c in acc],
        )
