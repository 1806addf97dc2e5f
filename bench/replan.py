"""Re-planning when a vehicle drops out: planner time, loss-to-verified-upload time, and F against a re-plan
from scratch, on a 60-task, 6-UAV mission with one vehicle lost at 40 % of the makespan.

1. ``planner.replan.replan`` wall and CPU seconds (stage 1 new pairs, stage 2, stage 3, deconfliction),
   with the plan's path store warm (as the service keeps it).
2. From the loss event to the new plan uploaded and download-verified on every changed vehicle: the
   re-plan, then ``gcs.mavlink.upload.upload_fleet`` of the new plan to ``sitl_mocks`` mock vehicles
   (one per UAV, in child processes) over loopback UDP (mission + fence + rally each, the GCS's own
   upload and read-back). Target <= 10 s.
3. F (eq. 6) of the remaining work from the loss on: the re-plan (default, and with every vehicle free
   to change, and insertion only) against the whole pipeline planning the remaining tasks from scratch
   for the surviving vehicles (each taking off from the depot again, its endurance left as budget).

States are taken from the plan at the loss time (``planner.replan.states_at``); the vehicle dropped is
the one with the most unserved tasks then. Writes docs/bench/replan.md (+ .json).

    .venv/bin/python -m bench.replan [--quick] [--preset paper-60-6] [--seed 1] [--at 0.4]
"""

from __future__ import annotations

import argparse
import statistics
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.common import machine, publish
from gcs.mavlink.protocol import LinkTiming
from gcs.mavlink.upload import UploadOptions, UploadResult, upload_fleet
from planner.context import PlanContext
from planner.model import Mission, Plan
from planner.paths.pathdb import MemoryPathStore
from planner.pipeline import plan_mission
from planner.replan import Replan, ReplanOptions, VehicleState, replan, states_at
from planner.scenarios import generate
from sitl_mocks.process_fleet import ProcessMockFleet, VehicleSpec
from tests.support.links import vehicle_links
from tests.support.plans import home_of

OUT = Path(__file__).resolve().parents[1] / "docs" / "bench"
TARGET_S = 10.0


def remaining_F(plan: Plan, mission: Mission, now: float, skip: set[str]) -> dict[str, float]:
    """F of eq. 6 on the flights from ``now`` on: each vehicle's time from now to its landing (realised)."""
    left = []
    for up in plan.uavs:
        if up.uav in skip or up.trajectory is None or up.trajectory.t[-1] <= now:
            continue
        left.append(up.trajectory.t[-1] - now)
    total = sum(left)
    makespan = max(left, default=0.0)
    return {"F": total + mission.objective.beta * makespan, "makespan": makespan, "total": total}


def scratch_mission(mission: Mission, result: Replan, states: dict[str, VehicleState], dropped: str) -> Mission:
    """The remaining tasks and the surviving vehicles as a fresh mission (from the depot, endurance left)."""
    served = set().union(*(st.served for st in states.values()))
    left = [t for t in mission.tasks if t.id not in served]
    fleet = [u.model_copy(update={"endurance": max(1.0, states[u.id].endurance_left)})
             for u in mission.fleet if u.id != dropped and u.id in states
             and (states[u.id].remaining or u.id in result.changed)]
    return mission.model_copy(update={"tasks": left, "fleet": fleet})


def timed_replan(mission: Mission, plan: Plan, states: dict[str, VehicleState], dropped: str,
                 store: MemoryPathStore, options: ReplanOptions | None = None) -> tuple[Replan, float, float]:
    """The re-plan with its wall and CPU seconds."""
    w0, c0 = time.perf_counter(), time.process_time()
    result = replan(mission, plan, states, {dropped}, path_store=store, options=options)
    return result, time.perf_counter() - w0, time.process_time() - c0




def loss_to_verified(mission: Mission, plan: Plan, states: dict[str, VehicleState], dropped: str,
                     store: MemoryPathStore) -> dict[str, Any]:
    """Seconds from the loss event to the re-plan verified on every changed vehicle: one mock vehicle per UAV,
    of its autopilot, in child processes (as vehicles are: not sharing the planner's interpreter)."""
    specs = [VehicleSpec(k + 1, u.autopilot, home_of(mission)) for k, u in enumerate(mission.fleet)]
    with ProcessMockFleet(specs, processes=2) as fleet:
        every = vehicle_links(fleet, [u.id for u in mission.fleet], timing=LinkTiming())
        t0 = time.perf_counter()
        result = replan(mission, plan, states, {dropped}, path_store=store)
        t1 = time.perf_counter()
        links = {u: every[u] for u in result.changed}
        uploads: dict[str, UploadResult] = upload_fleet(result.plan, mission, links,
                                                        UploadOptions(connect_timeout=10.0))
        t2 = time.perf_counter()
    verified = sorted(u for u, r in uploads.items() if r.state.value == "verified")
    return {
        "replan_s": t1 - t0,
        "upload_s": t2 - t1,
        "total_s": t2 - t0,
        "changed": list(result.changed),
        "verified": verified,
        "items": {u: r.mission_items for u, r in uploads.items()},
        "errors": {u: r.error for u, r in uploads.items() if r.error},
    }


def run(preset: str, seed: int, at: float, repeats: int) -> dict[str, Any]:
    mission = generate(preset, seed)
    store = MemoryPathStore()
    w0 = time.perf_counter()
    plan = plan_mission(mission, context=PlanContext(store=store))
    cold_s = time.perf_counter() - w0
    now = at * plan.objective.makespan
    states = states_at(mission, plan, now)
    dropped = max(states.values(), key=lambda st: (len(st.remaining), st.uav)).uav

    runs = [timed_replan(mission, plan, states, dropped, store) for _ in range(repeats)]
    result = runs[0][0]
    first = result.plan.model_dump(exclude={"timings"})
    same = all(r.plan.model_dump(exclude={"timings"}) == first for r, _, _ in runs)
    variants = {
        "default": result,
        "all vehicles free (change_cost 0)": timed_replan(mission, plan, states, dropped, store,
                                                          ReplanOptions(change_cost=0.0))[0],
        "fewest changes (change_cost 1e6)": timed_replan(mission, plan, states, dropped, store,
                                                         ReplanOptions(change_cost=1e6))[0],
    }
    scratch_m = scratch_mission(mission, result, states, dropped)
    w0 = time.perf_counter()
    scratch = plan_mission(scratch_m, context=PlanContext(store=store))
    scratch_s = time.perf_counter() - w0
    e2e = [loss_to_verified(mission, plan, states, dropped, store) for _ in range(repeats)]
    return {
        "preset": preset, "seed": seed, "at": at, "loss_time_s": now, "dropped": dropped,
        "plan_makespan_s": plan.objective.makespan, "cold_pipeline_s": cold_s,
        "unserved_of_dropped": len(states[dropped].remaining),
        "replan": {
            "wall_s": [w for _, w, _ in runs], "cpu_s": [c for _, _, c in runs],
            "timings": result.timings, "changed": list(result.changed), "reassigned": result.reassigned,
            "unplaceable": [u.model_dump() for u in result.unplaceable], "deterministic": same,
            "min_separation_m": result.plan.min_separation,
        },
        "objective": {
            name: {"matrix_F": r.plan.objective.F, "changed": len(r.changed),
                   "unplaceable": len(r.unplaceable), **remaining_F(r.plan, mission, now, {dropped})}
            for name, r in variants.items()
        },
        "scratch": {"wall_s": scratch_s, "matrix_F": scratch.objective.F, "unplaceable": len(scratch.unassigned),
                    "tasks": len(scratch_m.tasks), "vehicles": len(scratch_m.fleet),
                    **remaining_F(scratch, scratch_m, 0.0, set())},
        "loss_to_verified": e2e,
    }


def report(res: dict[str, Any], command: str) -> str:
    rp = res["replan"]
    wall = statistics.median(rp["wall_s"])
    lines = [
        "# Re-planning when a vehicle drops out",
        "",
        f"- command: `{command}`",
        f"- machine: {machine()}",
        f"- date: {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}",
        f"- mission: `{res['preset']}` seed {res['seed']}; plan makespan {res['plan_makespan_s']:.1f} s "
        f"(whole pipeline, cold: {res['cold_pipeline_s']:.1f} s); {res['dropped']} lost at "
        f"t = {res['loss_time_s']:.1f} s ({100 * res['at']:.0f} % of the makespan) with "
        f"{res['unserved_of_dropped']} unserved tasks",
        "",
        "## 1. Planner re-plan time (path store warm)",
        "",
        f"- wall {wall:.2f} s (median of {len(rp['wall_s'])}: "
        f"{', '.join(f'{w:.2f}' for w in rp['wall_s'])}), CPU {statistics.median(rp['cpu_s']):.2f} s; "
        f"{wall / res['cold_pipeline_s']:.2f}x the cold pipeline's wall time",
        "- per step (first run): " + ", ".join(f"{k} {v:.2f} s" for k, v in rp["timings"].items()),
        f"- changed vehicles: {', '.join(rp['changed']) or 'none'}; reassigned: "
        f"{', '.join(f'{t} -> {u}' for t, u in sorted(rp['reassigned'].items())) or 'none'}",
        f"- unplaceable: {len(rp['unplaceable'])}"
        + "".join(f"\n  - {u['task']}: {u['reason']}" for u in rp["unplaceable"]),
        f"- closest approach from the loss on: {rp['min_separation_m']:.1f} m; same plan on every repeat: "
        f"{rp['deterministic']}",
        "",
    ]
    return "\n".join(lines + _loss_to_verified_lines(res) + _objective_lines(res)) + "\n"


def _loss_to_verified_lines(res: dict[str, Any]) -> list[str]:
    """Section 2: per run the loss event to the new plan verified on every changed vehicle, against the target."""
    e2e = [r["total_s"] for r in res["loss_to_verified"]]
    worst = max(e2e)
    lines = [
        "## 2. Loss event to the new plan verified on every changed vehicle (mock vehicles, loopback UDP)",
        "",
        "| run | re-plan s | upload + verify s | total s | changed | verified | items |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, r in enumerate(res["loss_to_verified"]):
        lines.append(f"| {k + 1} | {r['replan_s']:.2f} | {r['upload_s']:.2f} | {r['total_s']:.2f} | "
                     f"{', '.join(r['changed'])} | {len(r['verified'])}/{len(r['changed'])} | "
                     f"{', '.join(f'{u}: {n}' for u, n in sorted(r['items'].items()))} |")
        for u, e in sorted(r["errors"].items()):
            lines.append(f"  - {u}: {e}")
    met = worst <= TARGET_S and all(len(r["verified"]) == len(r["changed"]) for r in res["loss_to_verified"])
    lines += [
        "",
        f"Target <= {TARGET_S:g} s: {'met' if met else 'NOT met'} (worst {worst:.2f} s, median "
        f"{statistics.median(e2e):.2f} s).",
    ]
    return lines


def _objective_lines(res: dict[str, Any]) -> list[str]:
    """Section 3: F (eq. 6) of the remaining work per re-plan variant against planning it from scratch."""
    sc = res["scratch"]
    lines = [
        "",
        "## 3. F (eq. 6) of the remaining work against planning it from scratch",
        "",
        f"From scratch: the whole pipeline on the {sc['tasks']} unserved tasks and the {sc['vehicles']} vehicles "
        f"still flying, each from the depot with its endurance left ({sc['wall_s']:.1f} s, "
        f"{sc['unplaceable']} unplaceable). Realised F: the flights' times from the loss to landing "
        "(holds and waits included); matrix F: stage 2's F on the travel-time matrices.",
        "",
        "| re-plan | changed | unplaceable | realised F | makespan s | vs scratch | matrix F |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, o in res["objective"].items():
        lines.append(f"| {name} | {o['changed']} | {o['unplaceable']} | {o['F']:.1f} | {o['makespan']:.1f} | "
                     f"{o['F'] / sc['F']:.3f} | {o['matrix_F']:.1f} |")
    lines.append(f"| from scratch (pipeline) | {sc['vehicles']} | {sc['unplaceable']} | {sc['F']:.1f} | "
                 f"{sc['makespan']:.1f} | 1.000 | {sc['matrix_F']:.1f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--quick", action="store_true", help="1 repeat instead of 3")
    ap.add_argument("--preset", default="paper-60-6")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--at", type=float, default=0.4, help="loss time as a share of the plan's makespan")
    args = ap.parse_args(argv)
    command = "python -m bench.replan" + (" --quick" if args.quick else "")
    if (args.preset, args.seed, args.at) != ("paper-60-6", 1, 0.4):
        command += f" --preset {args.preset} --seed {args.seed} --at {args.at:g}"
    res = run(args.preset, args.seed, args.at, 1 if args.quick else 3)
    publish(OUT, "replan_quick" if args.quick else "replan", report(res, command), command, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
