"""The stepping core of a SUMO network with inflows and exits (the merge, a user's ``.sumocfg``):
every vehicle in the network sampled each step, each AV deciding, SUMO's collisions and
teleports counted.

Each step, for every vehicle in the network: speed, SUMO's acceleration, fuel rate, its position
along the road (``OpenRoad.position``: the merge's main-line metres, a user network's odometer),
the bumper gap to its leader (``getLeader`` plus its own minGap) and the leader's speed. Each AV
(``OpenRoad.is_av``) then decides as on the ring (``control.decide_and_apply``: state [gap,
speed, its lagged model's acceleration], the leader's preview, the vehicle behind it from
``getFollower`` plus that vehicle's minGap). Where SUMO finds none behind, a virtual follower
``FREE_ROAD_GAP_M`` behind at the AV's speed stands in. Ahead, an open road has gaps that a ring
does not: the Stackelberg AV's plans keep its gap within 45 m (Table I), and a leader farther
away (or none, to the end of the route) put it on its soft bounds, which let it drive past the
speed limit into the traffic ahead (measured, every highway vehicle an AV: 53 m/s and 45
collisions in 150 s). So a Stackelberg AV whose leader is more than ``FAR_GAP_M`` ahead sees a
virtual leader ``FAR_GAP_M`` ahead driving at the approach speed (``approach_speed``: from it,
braking at ``APPROACH_DECEL_MPS2`` over the remaining distance ends at the real leader's speed;
the speed limit at most, and without a leader): it reaches the real leader continuously as the
gap closes to ``FAR_GAP_M`` (counted: ``far_leader_steps``). The other controllers take any gap
and see the real leader (the free road: ``FREE_ROAD_GAP_M`` ahead at the speed limit). An AV is
handed to its controller at its first step in the network (or at ``engage_s``) with SUMO's speed
mode ``OPEN_ROAD_SPEED_MODE`` = 8 (every check off but the right of way at junctions), its speed
commanded with ``setSpeed`` (SUMO caps it by the checks kept; ``setAcceleration`` it does not);
a step where SUMO held an AV more than ``SLOWDOWN_TOL_MPS`` below its command is counted
(``junction_slowdowns``). The controllers follow one leader, and at the merge's zipper a ramp
vehicle joins in front of an AV from a lane the AV's ``getLeader`` does not see: with SUMO's
checks alone the AV drove into it (measured: 5 AV collisions in the 18 Stackelberg runs of
``bench/sumo_merge.py``, all at the merge point, the AV the collider, with speed mode 32 and
with 8). A road may therefore name a virtual leader (``OpenRoad.virtual_leader``, the merge's in
``merge_control``): where it is closer than SUMO's leader, the AV follows it (counted:
``virtual_leader_steps``). Last, an emergency brake: where the commanded speed would bring an AV
within ``EMERGENCY_GAP_M`` of its real leader in one step (that leader's speed held), the AV's
speed is set to the fastest that does not (``emergency_speed``), past its controller's
deceleration bound (counted: ``emergency_brakes``). SUMO's humans brake harder than the AV's a
>= -3 m/s^2 (Table I): behind a stop in the merge's queue a Stackelberg AV rear-ended one (1 of
21 runs of ``bench/sumo_merge.py``, share 0.1, pi/4, seed 0, at 3.3 m/s). An adaptive AV
(``--adapt``) learns the vehicle behind it online and starts again from its prior whenever
another vehicle takes that place (a vehicle merging in between, the follower turning off).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...controllers.followers import Follower
from ...controllers.model import LongitudinalModel
from ...controllers.params import AVParams
from ...irl.adaptive import AdaptiveAVFollower
from ...irl.online import Belief
from .control import (
    DT_S,
    LEADER_SEARCH_M,
    STACKELBERG,
    LeaderPreview,
    decide_and_apply,
    make_av,
)

FREE_ROAD_GAP_M = 250.0
FAR_GAP_M = 40.0                # the Stackelberg AV's view (its plans keep gaps <= 45 m)
APPROACH_DECEL_MPS2 = 2.0       # the far leader's approach: brake at this to its speed
AV_LIMITS = AVParams()          # the AV's acceleration bounds (Table I)
EMERGENCY_GAP_M = 0.5           # the emergency brake keeps at least this to the real leader
OPEN_ROAD_SPEED_MODE = 8        # SUMO's checks off, but the right of way at junctions
SLOWDOWN_TOL_MPS = 0.05


@dataclass
class OpenRoad:
    """How the core sees a network: a vehicle's road position [m] (``position(vehicle module,
    id)``), which ids are AVs, the induction loop whose vehicles count as passing (None:
    none), a hook given the ids SUMO inserted at each step (a user network decides there
    which are AVs), whether each vehicle's SUMO x, y and heading are kept (a recording of a
    user's network draws them), and a virtual leader of an AV (module docstring): given the
    AV's id, the trace so far and every vehicle's (speed, acceleration), its (gap [m], speed,
    acceleration), or None."""

    position: Callable[[Any, str], float]
    is_av: Callable[[str], bool]
    detector: str | None = None
    on_departed: Callable[[Any, list[str]], None] | None = None
    xy: bool = False
    virtual_leader: Callable[[str, OpenRoadTrace, dict[str, tuple[float, float]]],
                             tuple[float, float, float] | None] | None = None


@dataclass
class VehicleSeries:
    """One vehicle's samples while it was in the network: step index, position along the main
    line [m], speed [m/s], SUMO's acceleration [m/s^2], bumper gap [m] (NaN without a leader),
    the leader's speed [m/s] (NaN without one), fuel rate [mg/s], odometer [m]; where the
    road asks for them (``OpenRoad.xy``), SUMO's x, y [m] and heading [degrees]."""

    k: list[int] = field(default_factory=list)
    position_m: list[float] = field(default_factory=list)
    speed_mps: list[float] = field(default_factory=list)
    accel_mps2: list[float] = field(default_factory=list)
    gap_m: list[float] = field(default_factory=list)
    lead_speed_mps: list[float] = field(default_factory=list)
    fuel_mg_s: list[float] = field(default_factory=list)
    odometer_m: list[float] = field(default_factory=list)
    xy_m: list[tuple[float, float]] = field(default_factory=list)
    heading_deg: list[float] = field(default_factory=list)

    def arrays(self, k0: int = 0) -> dict[str, np.ndarray]:
        """Every series as an array, over the samples at step ``k0`` or later."""
        k = np.asarray(self.k)
        keep = k >= k0
        return {name: np.asarray(getattr(self, name), dtype=float)[keep]
                for name in ("k", "position_m", "speed_mps", "accel_mps2", "gap_m",
                             "lead_speed_mps", "fuel_mg_s", "odometer_m")}


@dataclass
class OpenRoadTrace:
    """What one run on an open network recorded: each vehicle's series (by id), the AVs'
    decision times [s], fallbacks by kind, the vehicles the detector saw and those that left
    the network, with the step of each,
    SUMO's collision and teleport counts, the vehicles inserted and still waiting at the end,
    the SSM output and wall times [s]; the slowest AV decision of each step [s] and, for a
    recorded run, each Stackelberg AV's planned speeds by (AV id, step)."""

    series: dict[str, VehicleSeries] = field(default_factory=dict)
    decision_s: list[float] = field(default_factory=list)
    fallbacks: dict[str, int] = field(default_factory=dict)
    detected: dict[str, int] = field(default_factory=dict)
    arrived: dict[str, int] = field(default_factory=dict)
    collisions: int = 0
    av_collisions: int = 0
    teleports: int = 0
    inserted: int = 0
    backlog: int = 0
    ssm_xml: str | None = None
    emission_class: str = ""
    wall_s: float = 0.0
    sumo_s: float = 0.0
    controller_s: float = 0.0
    plans: dict[tuple[str, int], np.ndarray] = field(default_factory=dict)
    slowest_step_s: dict[int, float] = field(default_factory=dict)
    beliefs: dict[str, list[Belief]] = field(default_factory=dict)
    junction_slowdowns: int = 0
    virtual_leader_steps: int = 0
    far_leader_steps: int = 0
    emergency_brakes: int = 0


def _sample(veh: Any, road: OpenRoad, out: OpenRoadTrace, k: int, ids: list[str],
            min_gap: dict[str, float]) -> dict[str, tuple[float, float]]:
    """Record step k of every vehicle; returns each one's (speed, acceleration)."""
    now: dict[str, tuple[float, float]] = {}
    leaders: dict[str, tuple[str, float]] = {}
    for vid in ids:
        if vid not in min_gap:
            min_gap[vid] = veh.getMinGap(vid)
            out.emission_class = out.emission_class or veh.getEmissionClass(vid)
        now[vid] = (veh.getSpeed(vid), veh.getAcceleration(vid))
        leader = veh.getLeader(vid, LEADER_SEARCH_M)
        if leader and leader[0]:
            leaders[vid] = (leader[0], leader[1] + min_gap[vid])
    for vid in ids:
        s = out.series.setdefault(vid, VehicleSeries())
        lead = leaders.get(vid)
        s.k.append(k)
        s.position_m.append(road.position(veh, vid))
        s.speed_mps.append(now[vid][0])
        s.accel_mps2.append(now[vid][1])
        s.gap_m.append(lead[1] if lead else math.nan)
        s.lead_speed_mps.append(now[lead[0]][0] if lead and lead[0] in now else math.nan)
        s.fuel_mg_s.append(veh.getFuelConsumption(vid))
        s.odometer_m.append(veh.getDistance(vid))
        if road.xy:
            s.xy_m.append(veh.getPosition(vid))
            s.heading_deg.append(veh.getAngle(vid))
    return now


def emergency_speed(gap_m: float, lead_speed_mps: float) -> float:
    """The fastest speed [m/s] for the next step that keeps at least ``EMERGENCY_GAP_M`` to a
    leader ``gap_m`` ahead holding ``lead_speed_mps`` (module docstring)."""
    return max(0.0, lead_speed_mps + (gap_m - EMERGENCY_GAP_M) / DT_S)


def approach_speed(gap_m: float, lead_speed_mps: float, limit_mps: float) -> float:
    """The speed of the virtual leader ``FAR_GAP_M`` ahead that stands for a leader
    ``gap_m`` ahead (module docstring): the speed from which braking at
    ``APPROACH_DECEL_MPS2`` over the distance between them ends at the leader's speed, at most
    the speed limit (the speed limit without a leader: ``gap_m`` infinite)."""
    room = max(gap_m - FAR_GAP_M, 0.0)
    return min(limit_mps, math.sqrt(lead_speed_mps ** 2 + 2.0 * APPROACH_DECEL_MPS2 * room))


def _behind(veh: Any, vid: str, now: dict[str, tuple[float, float]],
            min_gap: dict[str, float]) -> tuple[str, np.ndarray]:
    """The id ("" for none) and [gap, speed, acceleration] of the vehicle behind ``vid``
    (module docstring)."""
    follower = veh.getFollower(vid, FREE_ROAD_GAP_M)
    fid = follower[0] if follower else ""
    if fid and fid in now and follower[1] >= -1e-9:
        return fid, np.array([follower[1] + min_gap.get(fid, 0.0), *now[fid]])
    return "", np.array([FREE_ROAD_GAP_M, now[vid][0], 0.0])


@dataclass
class _AV:
    """One AV of the run: its controller, its lagged model's acceleration state and the id
    of the vehicle behind it at the last step ("" for none yet), and the speed its last
    decision commanded for now."""

    follower: Follower
    accel_state_mps2: float
    behind_id: str = ""
    commanded_mps: float = math.nan


def _decide(veh: Any, job: Any, road: OpenRoad, out: OpenRoadTrace, k: int, vid: str, av: _AV,
            now: dict[str, tuple[float, float]], min_gap: dict[str, float],
            preview: LeaderPreview) -> None:
    """One AV's decision at step k (module docstring). An adaptive AV whose follower changed
    (``getFollower`` names another vehicle) restarts from its prior: a new human is behind."""
    if now[vid][0] < av.commanded_mps - SLOWDOWN_TOL_MPS:
        out.junction_slowdowns += 1
    s = out.series[vid]
    limit = job.network.speed_limit_mps
    gap, lead_v = s.gap_m[-1], s.lead_speed_mps[-1]
    lead_a = 0.0
    if not math.isfinite(gap):
        gap, lead_v = math.inf, limit
    elif not math.isfinite(lead_v):
        lead_v = limit
    else:
        lead_id = veh.getLeader(vid, LEADER_SEARCH_M)[0]
        lead_a = now[lead_id][1] if lead_id in now else 0.0
    if road.virtual_leader is not None:
        virtual = road.virtual_leader(vid, out, now)
        if virtual is not None and virtual[0] < gap:
            gap, lead_v, lead_a = virtual
            out.virtual_leader_steps += 1
    if job.av_controller == STACKELBERG and gap > FAR_GAP_M:
        gap, lead_v, lead_a = FAR_GAP_M, approach_speed(gap, lead_v, limit), 0.0
        out.far_leader_steps += 1
    elif not math.isfinite(gap):
        gap = FREE_ROAD_GAP_M
    behind_id, behind = _behind(veh, vid, now, min_gap)
    if behind_id != av.behind_id:
        if av.behind_id and behind_id and isinstance(av.follower, AdaptiveAVFollower):
            av.follower.restart(job.av_model)
        av.behind_id = behind_id or av.behind_id
    state = np.array([gap, now[vid][0], av.accel_state_mps2])
    av.accel_state_mps2, spent, decision, av.commanded_mps = decide_and_apply(
        veh, vid, av.follower, state, (lead_v, lead_a), behind, preview, by_speed=True)
    real_gap, real_v = s.gap_m[-1], s.lead_speed_mps[-1]
    if math.isfinite(real_gap) and math.isfinite(real_v):
        v_safe = emergency_speed(real_gap, real_v)
        if v_safe < av.commanded_mps:
            veh.setSpeed(vid, v_safe)
            # the lagged model's acceleration state, within the AV's bounds (Table I): the
            # controller is not given a state it could never be in
            av.accel_state_mps2 = min(max((v_safe - float(now[vid][0])) / DT_S,
                                          AV_LIMITS.accel_min_mps2), AV_LIMITS.accel_max_mps2)
            av.commanded_mps = v_safe
            out.emergency_brakes += 1
    out.decision_s.append(spent)
    out.slowest_step_s[k] = max(out.slowest_step_s.get(k, 0.0), spent)
    if decision.fallback:
        out.fallbacks[decision.fallback] = out.fallbacks.get(decision.fallback, 0) + 1
    if job.record_dir and decision.plan_speed_mps is not None:
        out.plans[(vid, k)] = np.asarray(decision.plan_speed_mps, dtype=float)


def run_steps(sumo: Any, job: Any, road: OpenRoad, out: OpenRoadTrace, *, engage_k: int,
              model: LongitudinalModel) -> None:
    """The run's steps (module docstring) in the started simulation ``sumo``: ``job`` is the
    run (``steps``, ``network.speed_limit_mps``, ``preview``, ``record_dir`` and what
    ``control.make_av`` reads); fills ``out``, its libsumo and controller times included."""
    veh = sumo.vehicle
    preview = LeaderPreview(model.horizon, job.preview, job.network.speed_limit_mps)
    avs: dict[str, _AV] = {}
    min_gap: dict[str, float] = {}
    sumo_s = ctrl_s = 0.0
    colliding: set[tuple[str, str]] = set()
    t0 = time.perf_counter()
    sumo.simulationStep()
    for k in range(job.steps + 1):
        if road.on_departed is not None:
            road.on_departed(veh, list(sumo.simulation.getDepartedIDList()))
        for vid in sumo.simulation.getArrivedIDList():
            out.arrived.setdefault(vid, k)
        ids = list(veh.getIDList())
        now = _sample(veh, road, out, k, ids, min_gap)
        if road.detector is not None:
            for vid in sumo.inductionloop.getLastStepVehicleIDs(road.detector):
                out.detected.setdefault(vid, k)
        if k == job.steps:
            break
        t1 = time.perf_counter()
        sumo_s += t1 - t0
        if k >= engage_k:
            for vid in ids:
                if road.is_av(vid):
                    if vid not in avs:
                        veh.setSpeedMode(vid, OPEN_ROAD_SPEED_MODE)
                        avs[vid] = _AV(make_av(job, model), now[vid][1])
                    _decide(veh, job, road, out, k, vid, avs[vid], now, min_gap, preview)
        t0 = time.perf_counter()
        ctrl_s += t0 - t1
        sumo.simulationStep()
        pairs = {(c.collider, c.victim) for c in sumo.simulation.getCollisions()}
        for collider, victim in pairs - colliding:
            out.collisions += 1
            out.av_collisions += int(road.is_av(collider) or road.is_av(victim))
        colliding = pairs
        out.teleports += sumo.simulation.getStartingTeleportNumber()
    out.sumo_s, out.controller_s = sumo_s, ctrl_s
    out.beliefs = {vid: list(av.follower.beliefs) for vid, av in avs.items()
                   if isinstance(av.follower, AdaptiveAVFollower)}
