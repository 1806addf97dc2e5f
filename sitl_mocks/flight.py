"""The mock's flight model: each autopilot's waypoint navigation, flown by the parameters it was sent.

What the real stacks do (their sources, and the city flights in ``tests/data/flights``):

- ArduCopter 4.7 (AC_WPNav / AP_Math SCurve / AC_PosControl): a leg is flown along the straight line
  at WPNAV_SPEED (cm/s, the speed along the 3D line), no faster vertically than WPNAV_SPEED_UP /
  WPNAV_SPEED_DN, accelerating at WPNAV_ACCEL / WPNAV_ACCEL_Z with the jerk WPNAV_JERK; a waypoint
  without a hold is passed at the speed the turn into the next leg allows (the S-curves of the two legs
  overlap), one with a hold or before a landing is stopped at. NAV_TAKEOFF climbs at WPNAV_SPEED_UP;
  NAV_LAND flies to its position at the current height, then descends at WPNAV_SPEED_DN down to
  LAND_ALT_LOW and at LAND_SPEED below it. GUIDED targets go through the position controller's own
  shaping (PSC_JERK_XY / PSC_JERK_Z, the WPNAV accelerations).
- PX4 v1.16 (FlightTaskAuto, PositionSmoothing / VelocitySmoothing): MPC_XY_CRUISE horizontally,
  MPC_Z_V_AUTO_UP / DN vertically, MPC_ACC_HOR / MPC_JERK_AUTO; a waypoint is passed once within its
  acceptance radius (the item's param2, else NAV_ACC_RAD) at the speed the turn allows
  (``sqrt(a r / tan(turn / 2))``, PX4's computeMaxSpeedInWaypoint); takeoff at MPC_TKO_SPEED ramped
  in over MPC_TKO_RAMP_T; NAV_LAND descends while it closes on its position, at MPC_Z_V_AUTO_DN above
  MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2, in between interpolated. OFFBOARD position +
  velocity setpoints through the position controller (MPC_XY_P / MPC_Z_P gains, limited by
  MPC_XY_VEL_MAX / MPC_ACC_HOR_MAX).

The vehicle is a point mass whose acceleration follows a commanded one with a bounded jerk; the command
is the velocity error over ``response`` seconds, bounded by the accelerations above.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]

_REAL32, _INT8, _INT32 = 9, 2, 6  # MAV_PARAM_TYPE
# The navigation parameters each stack has, with its own defaults (ArduCopter in its units, cm and cm/s).
NAVIGATION_PARAMETERS: dict[str, dict[str, tuple[int, float]]] = {
    "ardupilot": {
        "WPNAV_SPEED": (_REAL32, 1000.0), "WPNAV_SPEED_UP": (_REAL32, 250.0), "WPNAV_SPEED_DN": (_REAL32, 150.0),
        "WPNAV_ACCEL": (_REAL32, 250.0), "WPNAV_ACCEL_Z": (_REAL32, 100.0), "WPNAV_JERK": (_REAL32, 1.0),
        "WPNAV_RADIUS": (_REAL32, 200.0), "LAND_SPEED": (_REAL32, 50.0), "LAND_SPEED_HIGH": (_REAL32, 0.0),
        "LAND_ALT_LOW": (_REAL32, 1000.0), "PSC_JERK_XY": (_REAL32, 5.0), "PSC_JERK_Z": (_REAL32, 5.0),
        "GUID_TIMEOUT": (_REAL32, 3.0), "ATC_INPUT_TC": (_REAL32, 0.15),
    },
    "px4": {
        "MPC_XY_CRUISE": (_REAL32, 5.0), "MPC_XY_VEL_MAX": (_REAL32, 12.0), "MPC_ACC_HOR": (_REAL32, 3.0),
        "MPC_ACC_HOR_MAX": (_REAL32, 5.0), "MPC_JERK_AUTO": (_REAL32, 4.0), "MPC_Z_V_AUTO_UP": (_REAL32, 3.0),
        "MPC_Z_V_AUTO_DN": (_REAL32, 1.5), "MPC_Z_VEL_MAX_UP": (_REAL32, 3.0), "MPC_Z_VEL_MAX_DN": (_REAL32, 1.5),
        "MPC_TKO_SPEED": (_REAL32, 1.5), "MPC_TKO_RAMP_T": (_REAL32, 3.0), "MPC_LAND_SPEED": (_REAL32, 0.7),
        "MPC_LAND_ALT1": (_REAL32, 10.0), "MPC_LAND_ALT2": (_REAL32, 5.0), "MPC_LAND_CRWL": (_REAL32, 0.3),
        "NAV_ACC_RAD": (_REAL32, 10.0),
        "MPC_XY_P": (_REAL32, 0.95), "MPC_Z_P": (_REAL32, 1.0), "MPC_ACC_UP_MAX": (_REAL32, 4.0),
        "MPC_ACC_DOWN_MAX": (_REAL32, 3.0), "MPC_XY_VEL_P_ACC": (_REAL32, 1.8), "MPC_XY_VEL_I_ACC": (_REAL32, 0.4),
        "MPC_Z_VEL_P_ACC": (_REAL32, 4.0), "MPC_Z_VEL_I_ACC": (_REAL32, 2.0), "MPC_TILTMAX_AIR": (_REAL32, 45.0),
    },
}


@dataclass(frozen=True)
class Navigation:
    """The limits one autopilot's navigation flies by (SI units), from its parameters."""

    horizontal: bool  # the cruise speed bounds the horizontal speed, else the speed along the leg
    per_leg: bool  # every leg planned rest to rest, the next blended in (ArduCopter's SCurve)
    speed: float
    speed_up: float
    speed_down: float
    accel: float
    accel_z: float
    jerk: float  # the mean jerk of a change of acceleration
    radius: float  # acceptance radius of a pass-through waypoint (PX4), the turn's radius (ArduCopter)
    takeoff_speed: float
    takeoff_ramp: float  # s over which the takeoff climb rate ramps in
    land_speed: float
    land_high: float  # descent rate above land_alt_high
    land_alt_high: float
    land_alt_low: float  # below: land_speed (PX4 interpolates between the two heights)
    position_gain: float  # trajectory mode: position error -> velocity, 1/s
    offboard_jerk: float

    @classmethod
    def of(cls, personality: str, p: Mapping[str, float]) -> Navigation:
        if personality == "ardupilot":
            cm = 0.01
            down = p["WPNAV_SPEED_DN"] * cm
            # WPNAV_SPEED bounds the horizontal speed too (a descending leg at 8 m/s flies 8.1 m/s, recorded);
            # SCurve's jerk rises and falls with the snap J pi / (2 ATC_INPUT_TC) (a copter leans to accelerate):
            # an acceleration change takes a / J + 2 ATC_INPUT_TC
            ramp = p["WPNAV_ACCEL"] * cm / max(p["WPNAV_JERK"], 0.1) + 2 * p["ATC_INPUT_TC"]
            return cls(True, True, p["WPNAV_SPEED"] * cm, p["WPNAV_SPEED_UP"] * cm, down, p["WPNAV_ACCEL"] * cm,
                       p["WPNAV_ACCEL_Z"] * cm, p["WPNAV_ACCEL"] * cm / ramp, p["WPNAV_RADIUS"] * cm,
                       p["WPNAV_SPEED_UP"] * cm, 0.0, p["LAND_SPEED"] * cm, (p["LAND_SPEED_HIGH"] * cm) or down,
                       p["LAND_ALT_LOW"] * cm, p["LAND_ALT_LOW"] * cm, 1.0, p["PSC_JERK_XY"])
        return cls(True, False, min(p["MPC_XY_CRUISE"], p["MPC_XY_VEL_MAX"]),
                   min(p["MPC_Z_V_AUTO_UP"], p["MPC_Z_VEL_MAX_UP"]),
                   min(p["MPC_Z_V_AUTO_DN"], p["MPC_Z_VEL_MAX_DN"]), min(p["MPC_ACC_HOR"], p["MPC_ACC_HOR_MAX"]),
                   min(p["MPC_ACC_UP_MAX"], p["MPC_ACC_DOWN_MAX"]), p["MPC_JERK_AUTO"], p["NAV_ACC_RAD"],
                   p["MPC_TKO_SPEED"], p["MPC_TKO_RAMP_T"], p["MPC_LAND_SPEED"],
                   min(p["MPC_Z_V_AUTO_DN"], p["MPC_Z_VEL_MAX_DN"]), p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"],
                   p["MPC_XY_P"], p["MPC_JERK_AUTO"])

    def descent_rate(self, height: float) -> float:
        """How fast the landing descends at ``height`` above home."""
        if height >= self.land_alt_high:
            return self.land_high
        if height <= self.land_alt_low or self.land_alt_high <= self.land_alt_low:
            return self.land_speed
        w = (height - self.land_alt_low) / (self.land_alt_high - self.land_alt_low)
        return self.land_speed + w * (self.land_high - self.land_speed)

    def rest_to_rest(self, length: float) -> float:
        """The top speed of a jerk-limited rest-to-rest profile over ``length`` m (ArduCopter's SCurve plans
        every leg so, the next one blended in as this one slows: a short leg is flown slowly).

        Up to speed and back: ``v^2 / a + v a / j = length``.
        """
        if not self.per_leg:
            return math.inf  # PX4 plans through its waypoints, not leg by leg
        a, t_j = self.accel, self.accel / max(self.jerk, 1e-6)
        return 0.5 * a * (-t_j + math.sqrt(t_j * t_j + 4.0 * max(length, 0.0) / a))

    def leg_speed(self, u: Vec, cap: float) -> float:
        """The speed along the unit direction ``u`` the limits allow (``cap``: the airframe's top speed)."""
        horiz = math.hypot(u[0], u[1])
        s = min(self.speed, cap)
        if self.horizontal and horiz > 1e-6:
            s = s / horiz
        vertical = self.speed_up if u[2] > 0 else self.speed_down
        if abs(u[2]) > 1e-6:
            s = min(s, vertical / abs(u[2]))
        return s

    def corner_speed(self, u_in: Vec, u_out: Vec, cap: float) -> float:
        """The speed a pass-through waypoint is flown at: the turn's (PX4's computeMaxSpeedInWaypoint)."""
        cos = float(np.clip(np.dot(u_in, u_out), -1.0, 1.0))
        turn = math.acos(cos)
        limit = min(self.leg_speed(u_in, cap), self.leg_speed(u_out, cap))
        if turn < 1e-3:
            return limit
        return min(limit, math.sqrt(self.accel * self.radius / math.tan(min(turn, math.pi - 1e-3) / 2)))


RELEASE = 4.0


class Body:
    """A point mass: position, velocity, acceleration (ENU m); the acceleration has a bounded jerk."""

    def __init__(self) -> None:
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.a = np.zeros(3)

    def rest(self) -> None:
        self.v = np.zeros(3)
        self.a = np.zeros(3)

    def fly(self, v_want: Vec, h: float, accel: float, accel_z: float, jerk: float, response: float = 0.25) -> None:
        """One step of ``h`` s towards the velocity ``v_want``."""
        a_cmd = (v_want - self.v) / max(response, h)
        horiz = float(np.hypot(a_cmd[0], a_cmd[1]))
        if horiz > accel:
            a_cmd[:2] *= accel / horiz
        a_cmd[2] = float(np.clip(a_cmd[2], -accel_z, accel_z))
        da = a_cmd - self.a
        step = float(np.linalg.norm(da))
        # the planners see a stop coming and ease off in time (SCurve, VelocitySmoothing): an acceleration
        # is let go of RELEASE times faster than it is built up
        limit = jerk * h * (RELEASE if float(np.dot(da, self.a)) < 0 else 1.0)
        if step > limit:
            da *= limit / step
        self.a = self.a + da
        self.v = self.v + self.a * h
        self.p = self.p + self.v * h


def approach(distance: float, v_end: float, accel: float, jerk: float) -> float:
    """The speed from which a jerk-limited vehicle can still slow to ``v_end`` within ``distance``.

    The braking takes ``accel / jerk`` s to build up: the distance left for it is shortened by that
    time at the current speed (as PX4's computeMaxSpeedFromDistance does).
    """
    if distance <= 0:
        return v_end
    t_j = accel / max(jerk, 1e-6)
    # v^2 = v_end^2 + 2 a (d - v t_j)  ->  v = -a t_j + sqrt((a t_j)^2 + v_end^2 + 2 a d)
    b = accel * t_j
    return max(v_end, -b + math.sqrt(b * b + v_end * v_end + 2.0 * accel * distance))


def follow_leg(body: Body, start: Vec, end: Vec, v_end: float, nav: Navigation, cap: float, h: float,
               cross_gain: float = 1.0) -> float:
    """One step along the straight leg ``start`` -> ``end``, to arrive at ``v_end``; returns the distance
    left along the leg (negative once past ``end``)."""
    leg = end - start
    length = float(np.linalg.norm(leg))
    if length < 1e-6:
        u = end - body.p
        d = float(np.linalg.norm(u))
        u = u / d if d > 1e-6 else np.zeros(3)
        left = d
        across = np.zeros(3)
    else:
        u = leg / length
        rel = body.p - start
        along = float(np.dot(rel, u))
        left = length - along
        across = rel - along * u
    speed = min(nav.leg_speed(u, cap) if np.any(u) else 0.0, approach(left, v_end, nav.accel, nav.jerk))
    v_want = speed * u - cross_gain * across
    if left < 0.5 and v_end <= 0.0:  # the last half metre of a stop: onto the point itself, no faster
        v_want = (end - body.p) * min(1.5, 0.5 * nav.jerk / nav.accel)  # than the jerk lets it settle
    body.fly(v_want, h, nav.accel, nav.accel_z, nav.jerk)
    return left


class SCurveLeg:
    """One straight leg of ArduCopter's SCurve, planned rest to rest (AP_Math/SCurve): the acceleration
    ramps in and out over ``ramp`` s (``Navigation.jerk``'s a / j), up to the leg's speed, at most
    ``speed``, cruise, and the mirror image down to rest at ``end``."""

    def __init__(self, start: Vec, end: Vec, nav: Navigation, cap: float) -> None:
        self.start, self.end = start.copy(), end.copy()
        leg = end - start
        self.length = float(np.linalg.norm(leg))
        self.u = leg / self.length if self.length > 1e-6 else np.zeros(3)
        top = nav.leg_speed(self.u, cap) if self.length > 1e-6 else 0.0
        ramp = nav.accel / max(nav.jerk, 1e-6)
        self.ramp = ramp
        self.speed = max(min(top, nav.rest_to_rest(self.length)), 1e-6)
        self.accel_time = self.speed / nav.accel + ramp  # 0 -> speed (the trapezoid of the acceleration)
        if self.speed < nav.accel * ramp:  # a leg too short to reach the acceleration: a triangle
            self.speed = max(min(top, self.length / (2 * ramp)), 1e-6)
            self.accel_time = 2 * ramp
        self.peak = self.speed / (self.accel_time - ramp)  # the acceleration held between the ramps
        cruise = max(0.0, self.length / self.speed - self.accel_time)
        self.total = 2 * self.accel_time + cruise

    def _rise(self, tau: float) -> tuple[float, float, float]:
        """(distance, speed, acceleration) ``tau`` s into the acceleration from rest."""
        r, a, ta = self.ramp, self.peak, self.accel_time
        tau = min(max(tau, 0.0), ta)
        if tau <= r:
            return a * tau**3 / (6 * r), a * tau * tau / (2 * r), a * tau / r
        s1, v1 = a * r * r / 6, a * r / 2
        if tau <= ta - r:
            d = tau - r
            return s1 + v1 * d + a * d * d / 2, v1 + a * d, a
        # the mirror image of the start: speed - rise(ta - tau)
        back = ta - tau
        return (self.speed * ta / 2 - (self.speed * back - a * back**3 / (6 * r)),
                self.speed - a * back * back / (2 * r), a * back / r)

    def at(self, t: float) -> tuple[float, float, float]:
        """(distance from ``start``, speed, acceleration along the leg) ``t`` s after it started."""
        if t >= self.total:
            return self.length, 0.0, 0.0
        if t <= self.accel_time:
            return self._rise(t)
        if t <= self.total - self.accel_time:
            return self.speed * self.accel_time / 2 + self.speed * (t - self.accel_time), self.speed, 0.0
        s, v, a = self._rise(self.total - t)
        return self.length - s, v, -a

    def braking(self, t: float) -> bool:
        return t >= self.total - self.accel_time


class SCurveChain:
    """ArduCopter's AC_WPNav on SCurve legs (``SCurve::advance_target_along_track``): the target is this
    leg's S-curve plus what is left of the previous one. At a pass-through ("fast") waypoint the next leg
    starts once this one brakes, has no more time left than the next one takes to accelerate, and the
    turn's midpoint stays within WPNAV_RADIUS at no more than the legs' speed; the two then run together
    (the corner is cut) and the waypoint counts as reached half-way through the turn."""

    def __init__(self) -> None:
        self.this: SCurveLeg | None = None
        self.t = 0.0
        self.prev: tuple[SCurveLeg, float] | None = None
        self.next: SCurveLeg | None = None
        self.next_t = 0.0  # > 0: the next leg has started
        self.reached = False

    def set_destination(self, position: Vec, destination: Vec, nav: Navigation, cap: float) -> None:
        """Fly to ``destination``: on from the leg just reached when it was a fast waypoint, else from rest."""
        nxt = self.next
        if self.reached and self.this is not None and nxt is not None and np.allclose(nxt.end, destination):
            self.prev, self.this, self.t = (self.this, self.t), nxt, self.next_t
        else:
            self.prev, self.this, self.t = None, SCurveLeg(position, destination, nav, cap), 0.0
        self.next, self.next_t, self.reached = None, 0.0, False

    def set_next(self, destination: Vec, nav: Navigation, cap: float) -> None:
        assert self.this is not None
        self.next = SCurveLeg(self.this.end, destination, nav, cap)

    def _turn_allowed(self, radius: float) -> bool:
        """The midpoint of a turn started now: within ``radius`` of the waypoint, no faster than the legs."""
        assert self.this is not None and self.next is not None
        half = 0.5 * (self.this.total - self.t)
        s, v, _ = self.this.at(self.t + half)
        s2, v2, _ = self.next.at(half)
        pos = (s - self.this.length) * self.this.u + s2 * self.next.u
        vel = v * self.this.u + v2 * self.next.u
        return float(np.linalg.norm(pos)) < radius and \
            float(np.linalg.norm(vel)) <= 1.01 * min(self.this.speed, self.next.speed)

    def step(self, h: float, radius: float) -> tuple[Vec, Vec, Vec]:
        """Advance ``h`` s (``radius``: WPNAV_RADIUS, m): the target's position, velocity and acceleration."""
        leg = self.this
        assert leg is not None
        self.t = min(self.t + h, leg.total)
        s, v, a = leg.at(self.t)
        p, vel, acc = leg.start + s * leg.u, v * leg.u, a * leg.u
        if self.prev is not None:
            old, t = self.prev
            t = min(t + h, old.total)
            self.prev = (old, t)
            s, v, a = old.at(t)
            p, vel, acc = p + (s - old.length) * old.u, vel + v * old.u, acc + a * old.u
        remaining = leg.total - self.t
        nxt = self.next
        if nxt is not None and self.next_t == 0.0 and leg.braking(self.t) and remaining <= nxt.accel_time \
                and self._turn_allowed(radius):
            self.next_t = 1e-9
        if nxt is not None and self.next_t > 0.0:
            self.next_t += h
            s, v, a = nxt.at(self.next_t)
            p, vel, acc = p + s * nxt.u, vel + v * nxt.u, acc + a * nxt.u
            self.reached = self.reached or self.next_t >= remaining
        elif remaining <= 0.0:
            self.reached = True
        return p, vel, acc
