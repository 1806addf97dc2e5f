"""Verified uploads of a plan to a fleet: build, connect, upload, download back, compare, report.

``upload_fleet`` is synchronous and runs one thread per vehicle (pymavlink and MAVSDK 4.x are both
blocking libraries); each vehicle has its own connection, system id, timing and backend, and a
failing vehicle never affects the others. A vehicle is reported VERIFIED only when every plan type
it was given was read back from it and matched item by item under its autopilot's rounding rules.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal, Protocol

import pymap3d

from gcs.mavlink.altitude import TERRAIN_FRAME
from gcs.mavlink.builder import BuildOptions, BuiltMission, LegTiming, MissionBuildError, build_mission
from gcs.mavlink.fence import FenceDecision, FenceOptions, build_fence
from gcs.mavlink.geodesy import AltitudeFrame
from gcs.mavlink.items import Autopilot, MissionItem, MissionType, compare_plans
from gcs.mavlink.protocol import (
    PARAM_TYPE_INT8,
    PARAM_TYPE_REAL32,
    FailureKind,
    LinkTiming,
    MissionClient,
    MissionProtocolError,
    Progress,
    float32,
)
from gcs.mavlink.states import PartResult as PartResult  # re-exported: one definition, in gcs.mavlink.states
from gcs.mavlink.states import UploadState as UploadState
from gcs.mavlink.terrain_data import ServedLink, TerrainServer
from gcs.mavlink.transport import Transport, TransportError, mavlink2, open_transport
from planner.model import Mission, Plan
from planner.world.world import World

Backend = Literal["pymavlink", "mavsdk"]


@dataclass(frozen=True)
class VehicleLink:
    """How to reach one vehicle. ``autopilot`` None: the UAV's own setting in the mission."""

    url: str
    autopilot: Autopilot | None = None
    backend: Backend = "pymavlink"
    system_id: int = 1
    component_id: int = 1
    signing_key: bytes | None = None
    timing: LinkTiming = field(default_factory=LinkTiming)


@dataclass(frozen=True)
class UploadOptions:
    build: BuildOptions = field(default_factory=BuildOptions)
    fence_options: FenceOptions = field(default_factory=FenceOptions)
    fence: bool = True
    rally: bool = True
    ceiling: bool = True  # with the fence, write its ceiling parameter (and confirm it by PARAM_VALUE)
    connect_timeout: float = 15.0
    verify_attempts: int = 2  # read-backs before a mismatch is final (a stale reply can spoil one)
    cancel: threading.Event | None = None
    # metres: the vehicle's HOME_POSITION must lie this close (horizontally) to the plan's depot, or nothing
    # is written (the mission's relative altitudes and the fence are the depot's); None: not checked
    home_limit: float | None = 20.0
    # metres: with altitudes relative to home, the home's AMSL altitude must be this close to the depot's
    # (else every waypoint flies that much off); None: not checked. AMSL uploads do not depend on it.
    home_alt_limit: float | None = 10.0
    terrain_timeout: float = 60.0  # seconds the vehicle gets to load a terrain-frame mission's DEM, served to it

    def __post_init__(self) -> None:
        if self.home_limit is not None and not self.home_limit > 0:
            raise ValueError("home_limit must be > 0 metres (or None to skip the home check)")


@dataclass(frozen=True)
class VehicleProgress:
    """Where one vehicle's upload is: phase ('connecting', 'mission upload', 'fence verify', ...)."""

    phase: str
    done: int = 0
    total: int = 0


@dataclass
class UploadResult:
    state: UploadState
    items_sent: int = 0
    items_verified: int = 0
    error: str | None = None
    mission_items: int = 0
    fence_items: int = 0
    rally_items: int = 0
    legs: list[LegTiming] = field(default_factory=list)
    fence_decisions: list[FenceDecision] = field(default_factory=list)
    ceiling: tuple[str, float] | None = None  # the autopilot parameter for the fence's top, metres
    ceiling_verified: bool = False  # the vehicle confirmed the ceiling parameter (PARAM_VALUE read back)
    ceiling_error: str | None = None  # why the ceiling was not confirmed, when it was asked for
    plan_ids: dict[str, int] = field(default_factory=dict)  # plan type -> the vehicle's id of the verified plan
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)
    # what the vehicle holds per plan type ('mission', 'fence', 'rally') and of the 'ceiling' parameter
    part_results: dict[str, PartResult] = field(default_factory=dict)
    home: tuple[float, float, float] | None = None  # the vehicle's HOME_POSITION (lat, lon, AMSL m)
    home_distance: float | None = None  # metres between that home and the plan's depot (horizontal)

    @property
    def ok(self) -> bool:
        return self.state is UploadState.VERIFIED

    @property
    def parts(self) -> dict[str, str]:
        """Each part's result as ``gcs upload`` prints it: 'verified', 'not uploaded (...)', 'refused by ...'."""
        return {name: part.text for name, part in self.part_results.items()}


class MissionBackend(Protocol):
    """What a vehicle connection must do for a verified upload (pymavlink or MAVSDK)."""

    def connect(self, timeout: float) -> None: ...
    def upload(self, items: list[MissionItem], mission_type: int, progress: Progress | None) -> None: ...
    def download(self, mission_type: int, progress: Progress | None) -> list[MissionItem]: ...
    def get_param(self, name: str, param_type: int) -> float: ...
    def set_param(self, name: str, value: float, param_type: int) -> float: ...
    def plan_id(self, mission_type: int) -> int | None: ...
    def close(self) -> None: ...


class HomeReader(Protocol):
    """A backend that can read the vehicle's HOME_POSITION (optional for a MissionBackend)."""

    def home(self) -> tuple[float, float, float] | None: ...


class PymavlinkBackend:
    """The mission protocol implemented here (gcs.mavlink.protocol) over any transport."""

    def __init__(self, link: VehicleLink, cancel: threading.Event, transport: Transport | None = None) -> None:
        self.link = link
        self.cancel = cancel
        self._transport = transport
        self.client: MissionClient | None = None
        self._acked: dict[int, int | None] = {}
        self._read: dict[int, int | None] = {}
        self.id_notes: list[str] = []

    def connect(self, timeout: float) -> None:
        if self._transport is None:
            self._transport = open_transport(self.link.url, signing_key=self.link.signing_key)
        self.client = MissionClient(self._transport, self.link.system_id, self.link.component_id,
                                    self.link.timing, self.cancel)
        self.client.wait_heartbeat(timeout, ready=True)

    def upload(self, items: list[MissionItem], mission_type: int, progress: Progress | None) -> None:
        assert self.client is not None
        self._acked[mission_type] = None  # a transfer that times out leaves no acknowledged id
        self._acked[mission_type] = self.client.upload(items, mission_type, progress)

    def download(self, mission_type: int, progress: Progress | None) -> list[MissionItem]:
        assert self.client is not None
        got = self.client.download(mission_type, progress)
        self._read[mission_type] = self.client.last_count_opaque_id
        return got

    def plan_id(self, mission_type: int) -> int | None:
        """The vehicle's id of the plan last read back (MISSION_COUNT.opaque_id); None when it sends none.

        The items have matched when this is asked, so an id other than the upload's MISSION_ACK gave is a
        stale acknowledgement (a lossy link duplicates and delays them) or a plan re-sent in between:
        worth a note (``id_notes``), not a failure.
        """
        read = self._read.get(mission_type)
        acked = self._acked.get(mission_type)
        if not read:
            return None
        if acked and acked != read:
            self.id_notes.append(f"plan type {mission_type}: id {acked:#010x} acknowledged, {read:#010x} read "
                                 "back with the verified items (a stale acknowledgement?)")
        return read

    def home(self) -> tuple[float, float, float] | None:
        assert self.client is not None
        return self.client.read_home()

    def _bytewise(self) -> bool:
        """PX4 bit-copies integer parameters into param_value; ArduPilot casts them (as MAVSDK tells them apart)."""
        assert self.client is not None
        beat = self.client.last_heartbeat
        return beat is not None and beat.autopilot == mavlink2.MAV_AUTOPILOT_PX4

    def get_param(self, name: str, param_type: int) -> float:
        assert self.client is not None
        return self.client.read_param(name, self._bytewise())[0]

    def set_param(self, name: str, value: float, param_type: int) -> float:
        assert self.client is not None
        return self.client.set_param(name, value, param_type, self._bytewise())

    def serve_terrain(self, server: TerrainServer, points: list[tuple[float, float]], timeout: float) -> str | None:
        """Serve the vehicle's TERRAIN_REQUESTs on this link until it closes; None once the vehicle has terrain
        data at every point, else why not."""
        assert self.client is not None and self._transport is not None
        link = ServedLink(self._transport, server)
        self._transport = self.client.transport = link
        return link.wait_ready(points, timeout, self.cancel)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()


def make_backend(link: VehicleLink, cancel: threading.Event) -> MissionBackend:
    if link.backend == "mavsdk":
        from gcs.mavlink.mavsdk_backend import MavsdkBackend

        backend: MissionBackend = MavsdkBackend(link, cancel)
        return backend
    return PymavlinkBackend(link, cancel)


@dataclass
class VehiclePlans:
    """What one vehicle gets: mission, fence and rally items, and the build's report."""

    built: BuiltMission
    fence: list[MissionItem]
    rally: list[MissionItem]
    decisions: list[FenceDecision]
    ceiling: tuple[str, float] | None = None
    notes: list[str] = field(default_factory=list)  # how the fence and rally were fitted to the vehicle
    skipped: dict[str, str] = field(default_factory=dict)  # plan type -> why it is not uploaded
    terrain: TerrainServer | None = None  # a terrain-frame mission: serves the vehicle's terrain from its DEM

    def parts(self) -> list[tuple[MissionType, list[MissionItem]]]:
        """The plan types in upload order, each with its items (mission first: the fence belongs to it)."""
        return [(MissionType.MISSION, self.built.items), (MissionType.FENCE, self.fence),
                (MissionType.RALLY, self.rally)]


def upload_world(mission: Mission, options: UploadOptions) -> World | None:
    """The obstacle world every vehicle's mission build of one upload shares (None when none needs it).

    Built once per upload, not per UAV and thinning retry: the builder keeps the items' chords clear of it.
    """
    if not (options.build.keep_clearance and mission.obstacles):
        return None
    return World.from_geometry(mission.bounds, mission.safety_margin, mission.obstacles)


def plans_for(plan: Plan, mission: Mission, uav: str, autopilot: Autopilot | None,
              options: UploadOptions, world: World | None = None) -> VehiclePlans:
    """Build the three plan types for one UAV (raises MissionBuildError with the reason).

    ``world``: the upload's obstacle world (``upload_world``); None lets the builder make its own.
    """
    uav_plan = next((u for u in plan.uavs if u.uav == uav), None)
    if uav_plan is None:
        raise MissionBuildError(f"{uav}: not in the plan (plan has {', '.join(u.uav for u in plan.uavs)})")
    built = build_mission(uav_plan, mission, autopilot, options.build, world=world)
    terrain = TerrainServer.for_mission(mission) if any(it.frame == TERRAIN_FRAME for it in built.items) else None
    if not (options.fence or options.rally):  # fitting a fence to a city costs seconds: only when asked for
        return VehiclePlans(built, [], [], [], None, [], {"fence": "no fence asked for", "rally": "no rally asked for"},
                            terrain)
    fp = build_fence(plan, mission, built.autopilot, options.fence_options)
    skipped: dict[str, str] = {}
    for name, wanted, fits in (("fence", options.fence, bool(fp.fence)), ("rally", options.rally, bool(fp.rally))):
        if not wanted:
            skipped[name] = f"no {name} asked for"
        elif not fits:
            skipped[name] = "it does not fit the vehicle"
    return VehiclePlans(built, fp.fence if options.fence else [], fp.rally if options.rally else [],
                        fp.decisions, fp.ceiling if options.fence and fp.fence else None,
                        fp.notes if options.fence else [], skipped, terrain)


def home_distance(home: tuple[float, float, float], depot: tuple[float, float, float]) -> float:
    """Horizontal metres between two geodetic positions (ellipsoidal ENU at ``depot``)."""
    e, n, _ = pymap3d.geodetic2enu(home[0], home[1], depot[2], depot[0], depot[1], depot[2])
    return float(math.hypot(e, n))


def verify(backend: MissionBackend, items: list[MissionItem], mission_type: int, autopilot: Autopilot,
           attempts: int = 2, progress: Progress | None = None) -> str | None:
    """Download the plan back and compare; None when it matches, else the first difference.

    A mismatch is re-read (up to ``attempts`` times) because a stale reply from an earlier transfer
    can spoil one read-back; a match is final since only the vehicle's store can produce it.
    """
    diff: str | None = "not read back"
    for _ in range(max(1, attempts)):
        got = backend.download(mission_type, progress)
        diff = compare_plans(items, got, autopilot)
        if diff is None:
            return None
    return diff


def upload_and_verify(backend: MissionBackend, items: list[MissionItem], mission_type: int, autopilot: Autopilot,
                      attempts: int = 2, upload_progress: Progress | None = None,
                      verify_progress: Progress | None = None, name: str = "plan") -> str | None:
    """Upload one plan type and read it back: None when verified, the difference when it does not match.

    Raises MissionProtocolError when it cannot tell. A transfer that timed out may have been accepted
    with only the final ACK lost, so the vehicle is asked what it holds before the upload is called
    failed; a plan accepted but not readable back is reported as such (the vehicle holds it, unverified).
    """
    try:
        backend.upload(items, mission_type, upload_progress)
    except MissionProtocolError as exc:
        if exc.kind is not FailureKind.TIMEOUT:
            raise
        try:
            if verify(backend, items, mission_type, autopilot, 1, verify_progress) is None:
                return None  # the vehicle took it; only its final MISSION_ACK was lost
        except MissionProtocolError:
            pass
        raise
    try:
        return verify(backend, items, mission_type, autopilot, attempts, verify_progress)
    except MissionProtocolError as exc:
        raise MissionProtocolError(exc.kind, f"{name} was accepted but could not be read back to verify it:"
                                   f" {exc}", exc.code) from exc


ARDUPILOT_FENCE_ALT_MAX_BIT = 1  # FENCE_TYPE bit of the maximum-altitude fence (AC_Fence.h AC_FENCE_TYPE_ALT_MAX)


def write_ceiling(backend: MissionBackend, autopilot: Autopilot, ceiling: tuple[str, float],
                  progress: Progress | None = None) -> list[str]:
    """Write the fence ceiling parameter and confirm it; returns notes for the operator.

    PX4: GF_MAX_VER_DIST (float, metres above home). ArduPilot: FENCE_ALT_MAX (float), and the
    max-altitude bit of FENCE_TYPE set (without it the value is stored but not enforced; the other
    bits are kept). FENCE_ENABLE is left to the operator (a vehicle-wide arming decision); a note says
    when it is off. Raises MissionProtocolError when a value is not confirmed.
    """
    name, metres = ceiling
    steps = 3 if autopilot == "ardupilot" else 1
    if progress:
        progress(0, steps)
    backend.set_param(name, metres, PARAM_TYPE_REAL32)
    notes: list[str] = []
    if autopilot == "ardupilot":
        types = int(backend.get_param("FENCE_TYPE", PARAM_TYPE_INT8))
        if progress:
            progress(1, steps)
        if not types & ARDUPILOT_FENCE_ALT_MAX_BIT:
            backend.set_param("FENCE_TYPE", types | ARDUPILOT_FENCE_ALT_MAX_BIT, PARAM_TYPE_INT8)
            notes.append(f"FENCE_TYPE {types} -> {types | ARDUPILOT_FENCE_ALT_MAX_BIT} (max-altitude fence on)")
        if progress:
            progress(2, steps)
        if int(backend.get_param("FENCE_ENABLE", PARAM_TYPE_INT8)) == 0:
            notes.append("FENCE_ENABLE is 0 on the vehicle: the fences are stored but not enforced until enabled")
    if progress:
        progress(steps, steps)
    return notes


def check_home(backend: MissionBackend, depot: tuple[float, float, float], limit: float | None,
               result: UploadResult) -> str | None:
    """Why the vehicle must not get this plan because of where its home is (None: it may).

    The mission's altitudes are relative to home and the plan was made for the depot: a vehicle whose
    HOME_POSITION is elsewhere would fly every waypoint offset. Read before anything is written.
    """
    if limit is None:
        return None
    reader = getattr(backend, "home", None)
    if reader is None:
        result.notes.append("home not checked: this backend does not read HOME_POSITION")
        return None
    home = reader()
    if home is None:
        return ("the vehicle reports no home position (HOME_POSITION): it cannot be checked against the plan's "
                "depot (no GPS fix yet?); nothing was written")
    result.home = home
    result.home_distance = home_distance(home, depot)
    if result.home_distance > limit:
        return (f"the vehicle's home is {result.home_distance:.0f} m from the plan's depot (limit {limit:g} m): "
                f"HOME_POSITION {home[0]:.7f}, {home[1]:.7f} vs depot {depot[0]:.7f}, {depot[1]:.7f}; "
                "nothing was written")
    return None


def check_home_altitude(result: UploadResult, depot: tuple[float, float, float], frame: AltitudeFrame,
                        limit: float | None) -> str | None:
    """With relative altitudes, why the vehicle's home altitude rules the plan out (None: it does not).

    Relative altitudes are written as heights above the depot, so they fly right only if the home the
    vehicle measures from is at the depot's AMSL altitude; AMSL items do not depend on the home.
    """
    if result.home is None or limit is None:
        return None
    dz = result.home[2] - depot[2]
    if frame is AltitudeFrame.AMSL:
        result.notes.append(f"home {dz:+.1f} m from the depot's altitude; altitudes are AMSL, so it does not matter")
        return None
    if abs(dz) > limit:
        return (f"the vehicle's home is at {result.home[2]:.1f} m AMSL, the plan's depot at {depot[2]:.1f} m "
                f"({dz:+.1f} m, limit {limit:g} m): altitudes relative to home would fly {dz:+.1f} m off; "
                "upload AMSL altitudes (--amsl) or set the vehicle's home; nothing was written")
    return None


def clear_part(backend: MissionBackend, mission_type: int, autopilot: Autopilot, name: str) -> str:
    """Empty one plan type on the vehicle (an upload of no items) and read it back; says what it holds.

    Raises MissionProtocolError when the vehicle cannot be shown to hold nothing of that type.
    """
    try:
        backend.upload([], mission_type, None)
        held = backend.download(mission_type, None)
    except MissionProtocolError as exc:
        raise MissionProtocolError(exc.kind, f"the vehicle refused the new {name} and its old {name} could not "
                                   f"be cleared: {exc}", exc.code) from exc
    if held:
        raise MissionProtocolError(FailureKind.MISMATCH, f"the vehicle refused the new {name} and still holds "
                                   f"{len(held)} old {name} items after a clear")
    return f"it holds no {name} (cleared and read back empty)"


def backup_mission(backend: MissionBackend, autopilot: Autopilot, result: UploadResult) -> list[MissionItem] | None:
    """ArduPilot's mission as it is before an upload, to put back if the upload fails.

    ArduPilot writes a mission upload into its storage as the items arrive (MISSION_COUNT truncates the
    stored mission, each MISSION_ITEM replaces one), so a transfer that fails half way leaves half a new
    mission; PX4 writes into its other dataman slot and switches only when the transfer completes.
    """
    if autopilot != "ardupilot":
        return None
    try:
        return backend.download(MissionType.MISSION, None)
    except MissionProtocolError as exc:
        if exc.kind is FailureKind.CANCELLED:
            raise
        result.notes.append(f"the vehicle's mission could not be read before the upload ({exc}): a failed "
                            "upload could not be undone")
        return None


def restore_mission(backend: MissionBackend, backup: list[MissionItem] | None, autopilot: Autopilot) -> str:
    """Put the mission that was there before back after a failed ArduPilot upload; says what the vehicle holds."""
    unsafe = ("the vehicle's mission may now be partly the new one (ArduPilot stores items as they arrive): "
              "do not fly it")
    if backup is None:
        return unsafe
    try:
        diff = upload_and_verify(backend, backup, MissionType.MISSION, autopilot, 2, None, None, "previous mission")
    except MissionProtocolError as exc:
        return f"putting the previous mission back failed ({exc}): {unsafe}"
    if diff is not None:
        return f"the previous mission put back reads back differently ({diff}): {unsafe}"
    return f"the previous mission ({len(backup)} items) was restored and verified"


class _VehicleRun:
    """One vehicle's verified upload, step by step: connect, check its home, send each part, confirm."""

    def __init__(self, plans: VehiclePlans, backend: MissionBackend, options: UploadOptions,
                 progress: Callable[[VehicleProgress], None] | None) -> None:
        self.plans, self.backend, self.options, self.progress = plans, backend, options, progress
        self.autopilot = plans.built.autopilot
        self.result = UploadResult(UploadState.FAILED, mission_items=len(plans.built.items),
                                   fence_items=len(plans.fence), rally_items=len(plans.rally),
                                   legs=plans.built.legs, fence_decisions=plans.decisions, ceiling=plans.ceiling,
                                   notes=[*plans.built.notes, *plans.notes],
                                   part_results={k: PartResult("skipped", why) for k, why in plans.skipped.items()})

    def report(self, phase: str) -> Progress:
        def cb(done: int, total: int) -> None:
            if self.progress:
                self.progress(VehicleProgress(phase, done, total))
        return cb

    def run(self) -> None:
        """Every step in order; the result says where it stopped and why."""
        if not (self.connect() and self.home_allows() and self.terrain_ready()):
            return
        for mtype, items in self.plans.parts():
            if mtype == MissionType.RALLY and self.plans.ceiling is not None and self.options.ceiling:
                self.write_ceiling(self.plans.ceiling)  # after the fence it belongs to
            if not items and mtype != MissionType.MISSION:
                continue
            if not self.send(mtype, items):
                return
        self.finish()

    def connect(self) -> bool:
        self.report("connecting")(0, 0)
        try:
            self.backend.connect(self.options.connect_timeout)
        except (MissionProtocolError, TransportError, OSError) as exc:
            self.result.state, self.result.error = UploadState.NO_LINK, str(exc)
            return False
        return True

    def home_allows(self) -> bool:
        """The vehicle's home is where the plan's depot is (else it is refused before anything is written)."""
        home, options = self.plans.built.home, self.options
        refusal = check_home(self.backend, home, options.home_limit, self.result)
        if refusal is None:
            refusal = check_home_altitude(self.result, home, options.build.altitude_frame, options.home_alt_limit)
        if refusal is not None:
            self.result.state, self.result.error = UploadState.REFUSED, refusal
        return refusal is None

    def terrain_ready(self) -> bool:
        """A terrain-frame mission: its DEM served on the link, and loaded by the vehicle at every terrain-frame
        item before anything is written (else refused, with the vehicle's own TERRAIN_REPORT as the reason)."""
        server = self.plans.terrain
        if server is None:
            return True
        points = [(it.x * 1e-7, it.y * 1e-7) for it in self.plans.built.items if it.frame == TERRAIN_FRAME]
        if isinstance(self.backend, PymavlinkBackend):
            refusal = self.backend.serve_terrain(server, points, self.options.terrain_timeout)
        else:
            refusal = "the GCS serves terrain data on pymavlink links only (--backend pymavlink)"
        if refusal is not None:
            self.result.state, self.result.error = UploadState.REFUSED, f"terrain frame refused: {refusal}"
            self.result.notes.append(server.summary())
        return refusal is None

    def write_ceiling(self, value: tuple[str, float]) -> None:
        """The ceiling parameter: confirmed, or the reason recorded (the rally upload still goes ahead)."""
        try:
            self.result.notes += write_ceiling(self.backend, self.autopilot, value, self.report("ceiling"))
            self.result.ceiling_verified = True
        except MissionProtocolError as exc:
            if exc.kind is FailureKind.CANCELLED:
                raise
            self.result.ceiling_error = f"fence ceiling {value[0]} = {float32(value[1]):g} m not confirmed: {exc}"

    def send(self, mtype: MissionType, items: list[MissionItem]) -> bool:
        """Upload and verify one plan type; False when the upload must stop here (a mismatch)."""
        name, result, autopilot = mtype.name.lower(), self.result, self.autopilot
        backup = backup_mission(self.backend, autopilot, result) if mtype == MissionType.MISSION else None
        try:
            diff = upload_and_verify(self.backend, items, mtype, autopilot, self.options.verify_attempts,
                                     self.report(f"{name} upload"), self.report(f"{name} verify"), name)
        except MissionProtocolError as exc:
            self.refused(mtype, items, exc, backup)
            return True
        result.items_sent += len(items)
        if diff is not None:
            result.state = UploadState.MISMATCH
            result.error = f"{name} read back differs from the upload: {diff}"
            if mtype == MissionType.MISSION and autopilot == "ardupilot":
                result.error += f"; {restore_mission(self.backend, backup, autopilot)}"
            result.part_results[name] = PartResult("mismatch", diff)
            return False
        result.items_verified += len(items)
        result.part_results[name] = PartResult("verified")
        plan_id = self.backend.plan_id(mtype)
        if plan_id is not None:
            result.plan_ids[name] = plan_id
        return True

    def refused(self, mtype: MissionType, items: list[MissionItem], exc: MissionProtocolError,
                backup: list[MissionItem] | None) -> None:
        """A transfer that failed: the mission's failure ends the upload (re-raised); an optional part the
        vehicle refused is cleared, since its old one may contradict the new mission."""
        name, autopilot = mtype.name.lower(), self.autopilot
        if mtype == MissionType.MISSION and autopilot == "ardupilot" and exc.kind is not FailureKind.CANCELLED:
            raise MissionProtocolError(exc.kind, f"{exc}; {restore_mission(self.backend, backup, autopilot)}",
                                       exc.code) from exc
        if mtype == MissionType.MISSION or exc.kind not in (FailureKind.NACK, FailureKind.TOO_LARGE):
            raise exc
        self.result.items_sent += len(items)
        part = PartResult("refused", f"{exc}; {clear_part(self.backend, mtype, autopilot, name)}")
        self.result.part_results[name] = part
        self.result.notes.append(f"{name}: {part.text}")

    def finish(self) -> None:
        """Every part sent: verified, unless the ceiling parameter was asked for and not confirmed."""
        result = self.result
        if self.plans.ceiling is not None and self.options.ceiling:
            result.part_results["ceiling"] = (PartResult("verified") if result.ceiling_verified
                                              else PartResult("failed", result.ceiling_error))
        if result.ceiling_error is not None:
            result.state, result.error = UploadState.FAILED, result.ceiling_error
            return
        result.notes += getattr(self.backend, "id_notes", [])
        if self.plans.terrain is not None:
            result.notes.append(self.plans.terrain.summary())
        result.state = UploadState.VERIFIED
        self.report("verified")(result.items_verified, result.items_sent)


def upload_vehicle(
    plans: VehiclePlans,
    backend: MissionBackend,
    options: UploadOptions,
    progress: Callable[[VehicleProgress], None] | None = None,
) -> UploadResult:
    """Upload and verify one vehicle's plans over an already constructed backend."""
    start = time.monotonic()
    run = _VehicleRun(plans, backend, options, progress)
    result = run.result
    try:
        run.run()
    except MissionProtocolError as exc:
        result.state = UploadState.CANCELLED if exc.kind is FailureKind.CANCELLED else UploadState.FAILED
        result.error = str(exc)
    except (TransportError, OSError) as exc:
        result.state = UploadState.NO_LINK
        result.error = f"link error: {exc}"
    finally:
        backend.close()
        result.seconds = time.monotonic() - start
    return result


def upload_fleet(
    plan: Plan,
    mission: Mission,
    vehicles: Mapping[str, VehicleLink],
    options: UploadOptions | None = None,
    progress: Callable[[str, VehicleProgress], None] | None = None,
    world: World | None = None,
) -> dict[str, UploadResult]:
    """Upload ``plan`` to every vehicle in ``vehicles`` (UAV id -> link) at once; blocks until all finish.

    Returns one result per UAV id, in the order given. ``options.cancel`` stops every transfer.
    ``world``: the upload's obstacle world (``upload_world``), when the caller retries and keeps it;
    else it is built here, once for every vehicle.
    """
    options = options or UploadOptions()
    cancel = options.cancel or threading.Event()
    if world is None and vehicles:
        world = upload_world(mission, options)

    def one(uav: str, link: VehicleLink) -> UploadResult:
        try:
            plans = plans_for(plan, mission, uav, link.autopilot, options, world)
        except MissionBuildError as exc:
            return UploadResult(UploadState.REFUSED, error=str(exc))
        try:
            backend = make_backend(link, cancel)
        except (ValueError, TransportError, OSError) as exc:
            return UploadResult(UploadState.NO_LINK, error=str(exc), mission_items=len(plans.built.items))
        cb = (lambda p: progress(uav, p)) if progress else None
        return upload_vehicle(plans, backend, options, cb)

    if not vehicles:
        return {}
    with ThreadPoolExecutor(max_workers=min(32, len(vehicles)), thread_name_prefix="upload") as pool:
        futures = {uav: pool.submit(one, uav, link) for uav, link in vehicles.items()}
        results: dict[str, UploadResult] = {}
        for uav, fut in futures.items():
            try:
                results[uav] = fut.result()
            except Exception as exc:  # a bug in one vehicle's thread must not lose the others' results
                results[uav] = UploadResult(UploadState.FAILED, error=f"internal error: {exc!r}")
    return results
