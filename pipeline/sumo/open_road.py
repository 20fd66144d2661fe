"""The stepping core of a SUMO network with inflows and exits (the merge, a user's
``.sumocfg``): every vehicle in the network sampled each step, each AV deciding, SUMO's
collisions and teleports counted.

Each step, for every vehicle in the network: speed, SUMO's acceleration, fuel rate, its
position along the road (``OpenRoad.position``: the merge's main-line metres, a user network's
odometer), the bumper gap to its leader (``getLeader`` plus its own minGap) and the leader's
speed. Each AV (``OpenRoad.is_av``) then decides as on the ring (``control.decide_and_apply``:
state [gap, speed, its lagged model's acceleration], the leader's preview, the vehicle behind
it from ``getFollower`` plus that vehicle's minGap). Where SUMO finds no vehicle ahead (the road
ahead is empty to the end of the vehicle's route) the AV sees a virtual leader
``FREE_ROAD_GAP_M`` ahead at the speed limit; where it finds none behind, a virtual follower
``FREE_ROAD_GAP_M`` behind at the AV's speed. A Stackelberg AV whose gap is above its own
maximum (45 m) plans with its soft bounds (the ``soft-bounds`` fallback kind, counted as every
kind is). An AV is handed to its controller at its first step in the network (or at
``engage_s``), with SUMO's safety checks off (``setSpeedMode(id, 32)``). An adaptive AV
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
from ...irl.adaptive import AdaptiveAVFollower
from ...irl.online import Belief
from .control import LEADER_SEARCH_M, LeaderPreview, decide_and_apply, make_av

FREE_ROAD_GAP_M = 250.0


@dataclass
class OpenRoad:
    """How the core sees a network: a vehicle's road position [m] (``position(vehicle module,
    id)``), which ids are AVs, the induction loop whose vehicles count as passing (None:
    none), a hook given the ids SUMO inserted at each step (a user network decides there
    which are AVs), and whether each vehicle's SUMO x, y and heading are kept (a recording
    of a user's network draws them)."""

    position: Callable[[Any, str], float]
    is_av: Callable[[str], bool]
    detector: str | None = None
    on_departed: Callable[[Any, list[str]], None] | None = None
    xy: bool = False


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
    of the vehicle behind it at the last step ("" for none yet)."""

    follower: Follower
    accel_state_mps2: float
    behind_id: str = ""


def _decide(veh: Any, job: Any, out: OpenRoadTrace, k: int, vid: str, av: _AV,
            now: dict[str, tuple[float, float]], min_gap: dict[str, float],
            preview: LeaderPreview) -> None:
    """One AV's decision at step k (module docstring). An adaptive AV whose follower changed
    (``getFollower`` names another vehicle) restarts from its prior: a new human is behind."""
    s = out.series[vid]
    gap, lead_v = s.gap_m[-1], s.lead_speed_mps[-1]
    lead_a = 0.0
    if not math.isfinite(gap):
        gap, lead_v = FREE_ROAD_GAP_M, job.network.speed_limit_mps
    elif not math.isfinite(lead_v):
        lead_v = job.network.speed_limit_mps
    else:
        lead_id = veh.getLeader(vid, LEADER_SEARCH_M)[0]
        lead_a = now[lead_id][1] if lead_id in now else 0.0
    behind_id, behind = _behind(veh, vid, now, min_gap)
    if behind_id != av.behind_id:
        if av.behind_id and behind_id and isinstance(av.follower, AdaptiveAVFollower):
            av.follower.restart(job.av_model)
        av.behind_id = behind_id or av.behind_id
    state = np.array([gap, now[vid][0], av.accel_state_mps2])
    av.accel_state_mps2, spent, decision = decide_and_apply(
        veh, vid, av.follower, state, (lead_v, lead_a), behind, preview)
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
                        veh.setSpeedMode(vid, 32)
                        avs[vid] = _AV(make_av(job, model), now[vid][1])
                    _decide(veh, job, out, k, vid, avs[vid], now, min_gap, preview)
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
