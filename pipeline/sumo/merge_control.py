"""One run on the merge (``merge_network``): SUMO's humans on the highway and the ramp, AVs
among the highway's vehicles, every 0.1 s.

Who is an AV (``MergeJob.vehicles``): the highway's vehicles in departure order, vehicle i an
AV when floor((i + 1) s + o) > floor(i s + o) for the share s and an offset o in [0, 1) drawn
from the seed: evenly spaced, round(s n) of the first n for any n, the same sequence for every
controller at one seed. Ramp vehicles are always SUMO's humans (an AV would have to merge, and
the controllers here only follow). Ids: ``avNNNN`` and ``hwNNNN`` on the highway, ``rpNNNN``
on the ramp, NNNN the vehicle's number in the run's departure order.

Each step, for every vehicle in the network: speed, SUMO's acceleration, fuel rate, road and
lane position (as metres along the main line, ``MergeNetwork.position_m``), the bumper gap to
its leader (``getLeader`` plus its own minGap) and the leader's speed. Each AV then decides as
on the ring (``control.decide_and_apply``: state [gap, speed, its lagged model's
acceleration], the leader's preview, the vehicle behind it from ``getFollower`` plus that
vehicle's minGap). Where SUMO finds no vehicle ahead (the road ahead is empty to the end of the
network) the AV sees a virtual leader ``FREE_ROAD_GAP_M`` ahead at the speed limit; where it
finds none behind, a virtual follower ``FREE_ROAD_GAP_M`` behind at the AV's speed. A
Stackelberg AV whose gap is above its own maximum (45 m) plans with its soft bounds (the
``soft-bounds`` fallback kind, counted as every kind is).
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...controllers.followers import Follower
from ...controllers.model import LongitudinalModel
from ...controllers.params import HumanModel
from .control import (
    AV_COLOR,
    DT_S,
    HUMAN_COLOR,
    LEADER_SEARCH_M,
    LeaderPreview,
    decide_and_apply,
    import_libsumo,
    make_av,
    sumo_args,
)
from .humans import HumanDriver
from .merge_network import DETECTOR_ID, DOWNSTREAM, HIGHWAY, RAMP, MergeNetwork, departures

FREE_ROAD_GAP_M = 250.0


@dataclass(frozen=True)
class MergeJob:
    """One merge run, picklable: the network, the humans, the AV share, controller and angle,
    the AV's believed human, FollowerStopper's command speed [m/s], seed, steps of 0.1 s,
    SUMO's SSM device, the leader preview, when the controllers take over [s] and the folder
    of its recording (None: not recorded)."""

    run_id: str
    network: MergeNetwork
    human: HumanDriver
    av_share: float
    av_controller: str
    svo: float
    av_model: HumanModel
    command_speed_mps: float
    seed: int
    steps: int
    solver: str = "daqp"
    ssm: bool = True
    preview: str = "speed"
    engage_s: float = 0.0
    record_dir: str | None = None

    def vehicles(self) -> list[tuple[str, str, float]]:
        """(id, route, departure [s]) of every vehicle of the run, in departure order
        (module docstring)."""
        rng = np.random.default_rng([self.seed, 31])
        offset = float(rng.uniform())
        duration = self.steps * DT_S
        s = self.network.settings
        highway = departures(s.highway_veh_h, duration, rng)
        ramp = departures(s.ramp_veh_h, duration, rng)
        av = [math.floor((i + 1) * self.av_share + offset) > math.floor(i * self.av_share
                                                                        + offset)
              for i in range(highway.size)]
        streams = ([(float(t), "main", "av" if a else "hw") for t, a in zip(highway, av,
                                                                            strict=True)]
                   + [(float(t), "onramp", "rp") for t in ramp])
        streams.sort(key=lambda x: x[0])
        return [(f"{prefix}{n:04d}", route, t) for n, (t, route, prefix) in enumerate(streams)]

    @property
    def av_ids(self) -> tuple[str, ...]:
        return tuple(v for v, _, _ in self.vehicles() if v.startswith("av"))


def merge_routes_xml(job: MergeJob) -> str:
    """The vTypes, the two routes and every vehicle with its departure (module docstring)."""
    lines = ["<routes>", "  " + job.human.vtype_xml("human", HUMAN_COLOR),
             "  " + job.human.vtype_xml("av", AV_COLOR),
             f'  <route id="main" edges="{HIGHWAY} {DOWNSTREAM}"/>',
             f'  <route id="onramp" edges="{RAMP} {DOWNSTREAM}"/>']
    for vid, route, depart in job.vehicles():
        kind = "av" if vid.startswith("av") else "human"
        lines.append(f'  <vehicle id="{vid}" type="{kind}" route="{route}" depart="{depart:.1f}" '
                     'departSpeed="max" departPos="base"/>')
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


@dataclass
class VehicleSeries:
    """One vehicle's samples while it was in the network: step index, position along the main
    line [m], speed [m/s], SUMO's acceleration [m/s^2], bumper gap [m] (NaN without a leader),
    the leader's speed [m/s] (NaN without one), fuel rate [mg/s], odometer [m]."""

    k: list[int] = field(default_factory=list)
    position_m: list[float] = field(default_factory=list)
    speed_mps: list[float] = field(default_factory=list)
    accel_mps2: list[float] = field(default_factory=list)
    gap_m: list[float] = field(default_factory=list)
    lead_speed_mps: list[float] = field(default_factory=list)
    fuel_mg_s: list[float] = field(default_factory=list)
    odometer_m: list[float] = field(default_factory=list)

    def arrays(self, k0: int = 0) -> dict[str, np.ndarray]:
        """Every series as an array, over the samples at step ``k0`` or later."""
        k = np.asarray(self.k)
        keep = k >= k0
        return {name: np.asarray(getattr(self, name), dtype=float)[keep]
                for name in ("k", "position_m", "speed_mps", "accel_mps2", "gap_m",
                             "lead_speed_mps", "fuel_mg_s", "odometer_m")}


@dataclass
class MergeTrace:
    """What one merge run recorded: each vehicle's series (by id), the AVs' decision times
    [s], fallbacks by kind, the vehicles the detector saw with the step each was first seen,
    SUMO's collision and teleport counts, the vehicles inserted and still waiting at the end,
    the SSM output and wall times [s]; the slowest AV decision of each step [s] and, for a
    recorded run, each Stackelberg AV's planned speeds by (AV id, step)."""

    series: dict[str, VehicleSeries] = field(default_factory=dict)
    decision_s: list[float] = field(default_factory=list)
    fallbacks: dict[str, int] = field(default_factory=dict)
    detected: dict[str, int] = field(default_factory=dict)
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


def _sample(veh: Any, net: MergeNetwork, out: MergeTrace, k: int, ids: list[str],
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
        s.position_m.append(net.position_m(veh.getRoadID(vid), veh.getLanePosition(vid)))
        s.speed_mps.append(now[vid][0])
        s.accel_mps2.append(now[vid][1])
        s.gap_m.append(lead[1] if lead else math.nan)
        s.lead_speed_mps.append(now[lead[0]][0] if lead and lead[0] in now else math.nan)
        s.fuel_mg_s.append(veh.getFuelConsumption(vid))
        s.odometer_m.append(veh.getDistance(vid))
    return now


def _behind(veh: Any, vid: str, now: dict[str, tuple[float, float]],
            min_gap: dict[str, float]) -> np.ndarray:
    """[gap, speed, acceleration] of the vehicle behind ``vid`` (module docstring)."""
    follower = veh.getFollower(vid, FREE_ROAD_GAP_M)
    fid = follower[0] if follower else ""
    if fid and fid in now and follower[1] >= -1e-9:
        return np.array([follower[1] + min_gap.get(fid, 0.0), *now[fid]])
    return np.array([FREE_ROAD_GAP_M, now[vid][0], 0.0])


def simulate_merge(job: MergeJob) -> MergeTrace:
    """Run ``job`` in this process's libsumo (module docstring)."""
    sumo = import_libsumo()
    model = LongitudinalModel()
    preview = LeaderPreview(model.horizon, job.preview, job.network.speed_limit_mps)
    engage_k = int(round(job.engage_s / DT_S))
    avs: dict[str, tuple[Follower, list[float]]] = {}   # id -> controller, [a state]
    out = MergeTrace()
    min_gap: dict[str, float] = {}
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="socialav-merge-") as tmp:
        routes, ssm_file = Path(tmp) / "merge.rou.xml", Path(tmp) / "ssm.xml"
        routes.write_text(merge_routes_xml(job))
        additional = Path(tmp) / "merge.add.xml"
        additional.write_text(job.network.additional_xml)
        sumo.start([*sumo_args(job, routes, ssm_file), "-a", str(additional)])
        try:
            out.sumo_s, out.controller_s = _steps(sumo, job, out, avs, min_gap, preview,
                                                  engage_k, model)
            out.backlog = len(sumo.simulation.getPendingVehicles())
        finally:
            sumo.close()
        out.ssm_xml = ssm_file.read_text() if job.ssm and ssm_file.exists() else None
    out.inserted = len(out.series)
    out.wall_s = time.perf_counter() - t_start
    return out


def _steps(sumo: Any, job: MergeJob, out: MergeTrace, avs: dict[str, tuple[Follower, list[float]]],
           min_gap: dict[str, float], preview: LeaderPreview, engage_k: int,
           model: LongitudinalModel) -> tuple[float, float]:
    """The run's steps (module docstring); returns libsumo's and the controllers' time [s]."""
    veh = sumo.vehicle
    sumo_s = ctrl_s = 0.0
    colliding: set[tuple[str, str]] = set()
    t0 = time.perf_counter()
    sumo.simulationStep()
    for k in range(job.steps + 1):
        ids = list(veh.getIDList())
        now = _sample(veh, job.network, out, k, ids, min_gap)
        for vid in sumo.inductionloop.getLastStepVehicleIDs(DETECTOR_ID):
            out.detected.setdefault(vid, k)
        if k == job.steps:
            break
        t1 = time.perf_counter()
        sumo_s += t1 - t0
        if k >= engage_k:
            for vid in ids:
                if not vid.startswith("av"):
                    continue
                if vid not in avs:
                    veh.setSpeedMode(vid, 32)
                    avs[vid] = (make_av(job, model), [now[vid][1]])
                follower, a_state = avs[vid]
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
                state = np.array([gap, now[vid][0], a_state[0]])
                a_state[0], spent, decision = decide_and_apply(
                    veh, vid, follower, state, (lead_v, lead_a), _behind(veh, vid, now, min_gap),
                    preview)
                out.decision_s.append(spent)
                out.slowest_step_s[k] = max(out.slowest_step_s.get(k, 0.0), spent)
                if decision.fallback:
                    out.fallbacks[decision.fallback] = out.fallbacks.get(decision.fallback,
                                                                         0) + 1
                if job.record_dir and decision.plan_speed_mps is not None:
                    out.plans[(vid, k)] = np.asarray(decision.plan_speed_mps, dtype=float)
        t0 = time.perf_counter()
        ctrl_s += t0 - t1
        sumo.simulationStep()
        pairs = {(c.collider, c.victim) for c in sumo.simulation.getCollisions()}
        for collider, victim in pairs - colliding:
            out.collisions += 1
            out.av_collisions += int(collider.startswith("av") or victim.startswith("av"))
        colliding = pairs
        out.teleports += sumo.simulation.getStartingTeleportNumber()
    return sumo_s, ctrl_s
