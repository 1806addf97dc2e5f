"""The viewer's figures, built from a Plan and its Mission: a 3D scene with a time slider, and a Gantt chart.

Built here (plotly in Python) so the page only renders: obstacles as one mesh, depot, tasks, per UAV
its raw route (dashed) and smoothed trajectory (solid) in its own colour, a marker per UAV that the
slider's frames move along the trajectory, and per UAV the legs and services on a time axis.
Every id and name that plotly draws (its text is pseudo-HTML) is escaped with ``markup_escaped``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import plotly.graph_objects as go
import shapely
from numpy.typing import NDArray
from plotly.colors import qualitative
from shapely.geometry import Polygon

from gcs.api.text import markup_escaped
from gcs.jsontypes import JsonObject
from planner.model import (
    BoxObstacle,
    CylinderObstacle,
    MeshObstacle,
    Mission,
    Obstacle,
    Plan,
    PrismObstacle,
    UavPlan,
)

PALETTE = qualitative.Plotly + qualitative.D3 + qualitative.Dark24
FRAMES = 61  # slider positions
MAX_POINTS = 1500  # trajectory samples drawn per UAV

Mesh = tuple[list[tuple[float, float, float]], list[tuple[int, int, int]]]


def colour(i: int) -> str:
    return str(PALETTE[i % len(PALETTE)])


def _prism(polygon: list[tuple[float, float]], z0: float, z1: float) -> Mesh:
    """A vertical extrusion: constrained-Delaunay caps (non-convex footprints too) plus side walls."""
    poly = Polygon(polygon)
    if not poly.is_valid:
        poly = poly.buffer(0)
    ring = list(poly.exterior.coords)[:-1] if isinstance(poly, Polygon) else polygon
    n = len(ring)
    verts = [(x, y, z0) for x, y in ring] + [(x, y, z1) for x, y in ring]
    faces: list[tuple[int, int, int]] = []
    index = {(round(x, 6), round(y, 6)): i for i, (x, y) in enumerate(ring)}
    tris = shapely.constrained_delaunay_triangles(poly) if isinstance(poly, Polygon) else None
    for tri in getattr(tris, "geoms", []):
        ids = [index.get((round(x, 6), round(y, 6))) for x, y in list(tri.exterior.coords)[:3]]
        if all(i is not None for i in ids):
            a, b, c = (int(i) for i in ids)  # type: ignore[arg-type]
            faces += [(a, b, c), (a + n, b + n, c + n)]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    return verts, faces


def obstacle_mesh(o: Obstacle) -> Mesh:
    """Vertices and triangles of one obstacle for drawing."""
    if isinstance(o, BoxObstacle):
        (x0, y0, z0), (x1, y1, z1) = o.min, o.max
        return _prism([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], z0, z1)
    if isinstance(o, PrismObstacle):
        return _prism(list(o.polygon), o.z_min, o.z_max)
    if isinstance(o, CylinderObstacle):
        cx, cy = o.center
        ring = [(cx + o.radius * math.cos(a), cy + o.radius * math.sin(a))
                for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)]
        return _prism(ring, o.z_min, o.z_max)
    assert isinstance(o, MeshObstacle)
    return list(o.vertices), list(o.faces)


def _obstacles_trace(mission: Mission) -> go.Mesh3d:
    xs: list[float] = []
    ys: list[float] = []
    zs: list[float] = []
    ii: list[int] = []
    jj: list[int] = []
    kk: list[int] = []
    for o in mission.obstacles:
        verts, faces = obstacle_mesh(o)
        base = len(xs)
        for x, y, z in verts:
            xs.append(x)
            ys.append(y)
            zs.append(z)
        for a, b, c in faces:
            ii.append(a + base)
            jj.append(b + base)
            kk.append(c + base)
    return go.Mesh3d(x=xs, y=ys, z=zs, i=ii, j=jj, k=kk, color="#8c8c8c", opacity=0.45, name="obstacles",
                     flatshading=True, hoverinfo="skip", meta={"kind": "obstacles"}, showlegend=True)


def _trajectory(u: UavPlan) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    if u.trajectory is None or not u.trajectory.t:
        return None
    return np.asarray(u.trajectory.t, dtype=np.float64), np.asarray(u.trajectory.position, dtype=np.float64)


def _thin(t: NDArray[np.float64], p: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    if len(t) <= MAX_POINTS:
        return t, p
    idx = np.unique(np.linspace(0, len(t) - 1, MAX_POINTS).round().astype(int))
    return t[idx], p[idx]


def _position_at(traj: tuple[NDArray[np.float64], NDArray[np.float64]], when: float) -> list[float]:
    t, p = traj
    return [float(np.interp(when, t, p[:, k])) for k in range(3)]


_Trajectory = tuple[NDArray[np.float64], NDArray[np.float64]]  # (t, positions)


def scene_figure(plan: Plan, mission: Mission) -> go.Figure:
    """The 3D scene; its frames move one marker per UAV along its trajectory."""
    fig = go.Figure()
    fig.add_trace(_obstacles_trace(mission))
    d = mission.depot.position
    fig.add_trace(go.Scatter3d(x=[d[0]], y=[d[1]], z=[d[2]], mode="markers+text", text=["depot"],
                               marker={"size": 7, "color": "black", "symbol": "diamond"}, name="depot",
                               meta={"kind": "depot"}))
    fig.add_trace(go.Scatter3d(
        x=[t.position[0] for t in mission.tasks], y=[t.position[1] for t in mission.tasks],
        z=[t.position[2] for t in mission.tasks], mode="markers+text",
        text=[markup_escaped(t.id) for t in mission.tasks],
        textposition="top center", marker={"size": 4, "color": "#d62728", "symbol": "circle"}, name="tasks",
        meta={"kind": "tasks"},
    ))
    trajectories: dict[int, _Trajectory] = {}
    markers: list[int] = []
    for i, u in enumerate(plan.uavs):
        traj = _add_uav(fig, i, u)
        if traj is not None:
            trajectories[i] = traj
            markers.append(len(fig.data) - 1)
    end = max((float(tr[0][-1]) for tr in trajectories.values()), default=0.0)
    times = np.linspace(0.0, end, FRAMES) if end > 0 else np.zeros(1)
    fig.frames = [
        go.Frame(data=[go.Scatter3d(x=[x], y=[y], z=[z]) for x, y, z in
                       (_position_at(trajectories[i], float(when)) for i in trajectories)],
                 traces=markers, name=f"f{k}")
        for k, when in enumerate(times)
    ]
    _layout(fig, plan, mission, times)
    return fig


def _add_uav(fig: go.Figure, i: int, u: UavPlan) -> _Trajectory | None:
    """One UAV's route, trajectory and moving marker (the marker last); its trajectory, if it has one."""
    c = colour(i)
    label = markup_escaped(u.uav)
    route = [pt for leg in u.legs for pt in leg.raw_path]
    if route:
        r = np.asarray(route, dtype=np.float64)
        fig.add_trace(go.Scatter3d(x=r[:, 0], y=r[:, 1], z=r[:, 2], mode="lines", name=f"{label} route",
                                   line={"color": c, "width": 2, "dash": "dash"}, legendgroup=u.uav,
                                   meta={"kind": "route", "uav": u.uav}, hoverinfo="name"))
    traj = _trajectory(u)
    if traj is None:
        return None
    t, p = _thin(*traj)
    fig.add_trace(go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines", name=f"{label} trajectory",
                               line={"color": c, "width": 5}, legendgroup=u.uav, customdata=t,
                               hovertemplate="t=%{customdata:.1f} s",  # the (escaped) name beside it
                               meta={"kind": "trajectory", "uav": u.uav}))
    x, y, z = _position_at(traj, 0.0)
    fig.add_trace(go.Scatter3d(x=[x], y=[y], z=[z], mode="markers", name=f"{label} now",
                               marker={"size": 6, "color": c, "line": {"color": "black", "width": 1}},
                               legendgroup=u.uav, showlegend=False, meta={"kind": "marker", "uav": u.uav}))
    return traj


def _layout(fig: go.Figure, plan: Plan, mission: Mission, times: NDArray[np.float64]) -> None:
    """Title, axes at the mission's bounds, the time slider (one step a frame) and the Play button."""
    steps = [{"args": [[f"f{k}"], {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
                                   "transition": {"duration": 0}}],
              "label": f"{when:.0f}", "method": "animate"} for k, when in enumerate(times)]
    lo, hi = mission.bounds.min, mission.bounds.max
    fig.update_layout(
        title=f"{markup_escaped(plan.mission)}: F = {plan.objective.F:.1f} s, makespan {plan.objective.makespan:.1f} s",
        scene={"xaxis": {"title": {"text": "x east (m)"}, "range": [lo[0], hi[0]]},
               "yaxis": {"title": {"text": "y north (m)"}, "range": [lo[1], hi[1]]},
               "zaxis": {"title": {"text": "z up (m)"}, "range": [lo[2], hi[2]]},
               "aspectmode": "manual",
               "aspectratio": {"x": 1, "y": (hi[1] - lo[1]) / (hi[0] - lo[0]),
                               "z": max(0.2, (hi[2] - lo[2]) / (hi[0] - lo[0]))}},
        margin={"l": 0, "r": 0, "t": 40, "b": 0},
        legend={"x": 0, "y": 1},
        sliders=[{"active": 0, "currentvalue": {"prefix": "t = ", "suffix": " s", "font": {"size": 13}},
                  "pad": {"t": 10},
                  "font": {"size": 8}, "ticklen": 3,
                  "steps": steps, "name": "time"}],
        updatemenus=[{"type": "buttons", "showactive": False, "x": 0, "y": 0, "xanchor": "right",
                      "buttons": [{"label": "Play", "method": "animate",
                                   "args": [None, {"frame": {"duration": 80, "redraw": True},
                                                   "fromcurrent": True, "transition": {"duration": 0}}]}]}],
        meta={"times": [float(x) for x in times]},
    )


def timeline(plan: Plan, mission: Mission) -> dict[str, list[JsonObject]]:
    """Per UAV the intervals it flies legs, serves tasks and holds for deconfliction, seconds since start."""
    service = {t.id: t.service_time for t in mission.tasks}
    out: dict[str, list[JsonObject]] = {}
    for u in plan.uavs:
        t = u.departure_delay
        bars: list[JsonObject] = []
        for leg in u.legs:
            bars.append({"kind": "leg", "label": f"{leg.from_} → {leg.to}", "start": t, "duration": leg.duration})
            t += leg.duration
            hold = leg.hold if "hold" in leg.model_fields_set else service.get(leg.to, 0.0)  # older plans
            serve = min(service.get(leg.to, 0.0), hold)
            if serve > 0:
                bars.append({"kind": "service", "label": f"service {leg.to}", "start": t, "duration": serve})
            if hold - serve > 1e-9:
                bars.append({"kind": "hold", "label": f"deconfliction hold at {leg.to}", "start": t + serve,
                             "duration": hold - serve})
            t += hold
        out[u.uav] = bars
    return out


def gantt_figure(plan: Plan, mission: Mission) -> go.Figure:
    """One row per UAV: legs in the UAV's colour, services hatched grey, deconfliction holds dotted."""
    names = {"leg": "legs", "service": "services", "hold": "holds"}
    colours = {"service": "#bbbbbb", "hold": "#f0c36d"}
    patterns = {"leg": "", "service": "/", "hold": "."}
    fig = go.Figure()
    for i, (uav, bars) in enumerate(timeline(plan, mission).items()):
        for kind in ("leg", "service", "hold"):
            sel = [b for b in bars if b["kind"] == kind]
            if not sel:
                continue
            fig.add_trace(go.Bar(
                y=[markup_escaped(uav)] * len(sel), x=[b["duration"] for b in sel], base=[b["start"] for b in sel],
                orientation="h", name=f"{markup_escaped(uav)} {names[kind]}",
                text=[markup_escaped(b["label"]) for b in sel], textposition="none",
                hovertemplate="%{text}: %{base:.1f} s + %{x:.1f} s<extra></extra>",
                marker={"color": colours.get(kind, colour(i)), "pattern": {"shape": patterns[kind]},
                        "line": {"color": "white", "width": 1}},
                legendgroup=uav, showlegend=False, meta={"kind": kind, "uav": uav},
            ))
    fig.update_layout(
        barmode="overlay", title="Timeline (legs and services)", xaxis={"title": {"text": "t (s)"}},
        yaxis={"autorange": "reversed"}, margin={"l": 60, "r": 10, "t": 40, "b": 40}, height=60 + 40 * len(plan.uavs),
        shapes=[{"type": "line", "xref": "x", "yref": "paper", "x0": 0, "x1": 0, "y0": 0, "y1": 1,
                 "line": {"color": "black", "width": 2}, "name": "now"}],
    )
    return fig


def figures_json(plan: Plan, mission: Mission) -> str:
    """Both figures as one JSON document for the page."""
    scene = json.loads(scene_figure(plan, mission).to_json())
    gantt = json.loads(gantt_figure(plan, mission).to_json())
    n = sum(1 for u in plan.uavs if u.trajectory is not None and u.trajectory.t)
    return json.dumps({"scene": scene, "gantt": gantt, "uavs": [u.uav for u in plan.uavs], "trajectories": n})
