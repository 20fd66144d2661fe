"""One SUMO run: the humans are SUMO's, the AVs are socialav's controllers, every 0.1 s.

Each step (``simulate``): every vehicle's speed, acceleration, odometer, fuel rate and bumper
gap are read (``getLeader`` gives the gap minus the follower's own minGap: the minGap is added
back); then each AV decides with its controller (the loop's ``Follower`` protocol):

- its state is [bumper gap, SUMO's speed, the acceleration of its own lagged model] (eq. 2-3:
  the controllers' input u is the command of a vehicle with actuation lag rho = 0.45 s, which
  SUMO does not have; the AV keeps that model's acceleration state itself);
- ``Ahead``: its leader's speed now, and as the preview v_L[0..N] either that speed held
  (``preview="speed"``, the default: a constant-speed prediction) or the leader's SUMO
  acceleration held (``preview="accel"``: v_L[j] = v_L + a_L j dt, kept in [0, the speed
  limit]); plans are not shared between AVs: an AV behind an AV treats it as any leader;
- ``behind``: [gap, speed, acceleration] of the vehicle behind it (the human that the
  Stackelberg AV predicts with its believed human model).

The controllers take over at ``engage_s`` (default 0: from the start); before, the AVs drive
as SUMO's humans (a run that lets waves form first, then switches the AVs on). The
decision's input u is advanced through the controller's own model (``Follower.advance``,
the exact step of the lagged model) and SUMO gets the acceleration that takes its speed to
the model's next speed, (v[k+1] - v[k]) / dt, with ``setAcceleration`` (after
``setSpeedMode(id, 32)``: SUMO's safety checks off, the controller is in charge). Collisions
are warned and counted, never removed (``--collision.action warn``, ``--collision.mingap-
factor 0``: only a real overlap counts), and teleports are off (``--time-to-teleport -1``);
SUMO's reports of both are read every step: a collision counts once per pair and episode
(a pair that overlaps for several steps in a row is one collision).

Vehicles are inserted at standstill in ring order: slot i with its back at i L / N from the
start of ``ring_a``, shifted by a seeded uniform draw in [-jitter_m, jitter_m] (the seed's
initial disturbance); the ids are ``avNN`` for the AV slots and ``hvNN`` for the humans. Each
vehicle's ring position is where SUMO put it (``start_m``) plus its odometer.
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ...controllers.baselines import FollowerStopper, make_controller
from ...controllers.followers import Ahead, AVFollower, Decision, Follower
from ...controllers.model import LongitudinalModel
from ...controllers.params import HumanModel
from ...controllers.stackelberg import StackelbergController
from ...irl.adaptive import AdaptiveAVFollower
from ...irl.online import Belief, OnlineIRL
from .humans import VEHICLE_LENGTH_M, HumanDriver
from .network import RING_EDGES, RingNetwork

STACKELBERG = "stackelberg"
DT_S = 0.1
AV_COLOR = "1,0,0"
HUMAN_COLOR = "1,1,0"
LEADER_SEARCH_M = 1000.0
PREVIEWS = ("speed", "accel")
# Laps of the vehicles' routes beyond what the fastest vehicle could drive in the run.
SPARE_LAPS = 4


@dataclass(frozen=True)
class SumoJob:
    """One run, picklable: the ring, the humans, the AV slots (ring order) and controller, the
    angle, the AV's believed human, FollowerStopper's command speed [m/s], seed, steps of
    0.1 s, whether SUMO's SSM device runs, the leader preview (``PREVIEWS``), when the
    controllers take over [s] (before, the AVs drive as SUMO's humans), the folder of its
    recording (None: not recorded) and whether a Stackelberg AV learns the human behind it
    online (``adapt``: ``irl.adaptive.AdaptiveAVFollower``, as ``evaluate --adapt``)."""

    run_id: str
    network: RingNetwork
    human: HumanDriver
    n_vehicles: int
    av_slots: tuple[int, ...]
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
    jitter_m: float = 0.0
    record_dir: str | None = None
    adapt: bool = False

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        avs = set(self.av_slots)
        return tuple(f"{'av' if i in avs else 'hv'}{i:02d}" for i in range(self.n_vehicles))

    def slot_positions_m(self) -> np.ndarray:
        """Each slot's back along the ring [m]: i L / N, shifted by a uniform draw in
        [-jitter_m, jitter_m] from the seed (module docstring)."""
        n, ring = self.n_vehicles, self.network.length_m
        shift = np.random.default_rng([self.seed, 30]).uniform(-1.0, 1.0, n) * self.jitter_m
        return np.arange(n) * ring / n + shift

    @property
    def av_ids(self) -> tuple[str, ...]:
        return tuple(self.vehicle_ids[i] for i in self.av_slots)


@dataclass
class SimTrace:
    """What one run recorded, (T, N) arrays in ring order (``SumoJob.vehicle_ids``): t_s [s],
    speed [m/s], SUMO's acceleration [m/s^2], bumper gap to the leader [m], odometer [m], fuel
    rate [mg/s]; the AVs' decision times [s] (T, n_AV) and fallbacks; SUMO's collision and
    teleport counts; the SSM output file (None without the device); wall times [s]; for a
    recorded run, each Stackelberg AV's planned speeds by (AV id, step); of an adaptive run,
    each AV's beliefs from its prior through every update."""

    t_s: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    gap_m: np.ndarray
    odometer_m: np.ndarray
    fuel_mg_s: np.ndarray
    decision_s: np.ndarray
    start_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fallbacks: dict[str, int] = field(default_factory=dict)
    collisions: int = 0
    av_collisions: int = 0
    teleports: int = 0
    ssm_xml: str | None = None
    emission_class: str = ""
    wall_s: float = 0.0
    sumo_s: float = 0.0
    controller_s: float = 0.0
    plans: dict[tuple[str, int], np.ndarray] | None = None
    beliefs: dict[str, list[Belief]] = field(default_factory=dict)


def import_libsumo():  # type: ignore[no-untyped-def]
    """libsumo, imported with its pyarrow version warning (printed on stdout) kept off."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        import libsumo
    return libsumo


def routes_xml(job: SumoJob) -> str:
    """The vTypes, the two looping routes and the vehicles at standstill (module docstring)."""
    ring = job.network
    laps = math.ceil(job.steps * DT_S * ring.speed_limit_mps / ring.length_m) + SPARE_LAPS
    a, b = RING_EDGES
    lines = ["<routes>", "  " + job.human.vtype_xml("human", HUMAN_COLOR),
             "  " + job.human.vtype_xml("av", AV_COLOR),
             f'  <route id="from_a" edges="{" ".join([a, b] * laps)}"/>',
             f'  <route id="from_b" edges="{" ".join([b, a] * laps)}"/>']
    avs = set(job.av_slots)
    backs = job.slot_positions_m()
    for i, vid in enumerate(job.vehicle_ids):
        edge, front = ring.edge_position(float(backs[i]) + VEHICLE_LENGTH_M)
        lines.append(f'  <vehicle id="{vid}" type="{"av" if i in avs else "human"}" '
                     f'route="from_{"a" if edge == a else "b"}" depart="0" '
                     f'departPos="{front:.3f}" departSpeed="0"/>')
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


def make_av(job: SumoJob | Any, model: LongitudinalModel) -> Follower:
    """The AV's controller: the Stackelberg AV at the job's angle believing ``av_model``, or
    a baseline / user class; FollowerStopper runs at the job's command speed. ``job`` is any
    run record with the ``SumoJob`` fields used here (the merge's ``MergeJob`` too)."""
    v_l = job.network.speed_limit_mps
    if job.av_controller == STACKELBERG and getattr(job, "adapt", False):
        def build(belief: Belief) -> StackelbergController:
            return StackelbergController.from_human(belief.human, job.svo, v_l, model=model,
                                                    solver=job.solver)

        return AdaptiveAVFollower(build, OnlineIRL(Belief(t_s=0.0, human=job.av_model), v_l,
                                                   model=model))
    if job.av_controller == STACKELBERG:
        return AVFollower(StackelbergController.from_human(job.av_model, job.svo, v_l,
                                                           model=model, solver=job.solver))
    follower = make_controller(job.av_controller, speed_limit_mps=v_l, model=model)
    if isinstance(follower, FollowerStopper):
        follower.settings = replace(follower.settings, command_speed_mps=job.command_speed_mps)
    return follower


def sumo_args(job: SumoJob | Any, routes: Path, ssm_file: Path) -> list[str]:
    """SUMO's command line of a run (module docstring): collisions warned, no teleports; the
    network is the job's ``net_xml``, written beside ``routes``."""
    net = routes.with_name("network.net.xml")
    net.write_text(job.network.net_xml)
    args = ["sumo", "-n", str(net), "-r", str(routes),
            "--step-length", str(DT_S), "--seed", str(job.seed), "--no-step-log", "true",
            "--no-warnings", "true", "--collision.action", "warn",
            "--collision.mingap-factor", "0", "--time-to-teleport", "-1",
            "--begin", "0", "--end", str(job.steps * DT_S + 1.0)]
    if job.ssm:
        args += ["--device.ssm.probability", "1", "--device.ssm.measures", "TTC DRAC",
                 "--device.ssm.thresholds", "3.0 3.0", "--device.ssm.file", str(ssm_file)]
    return args


def _ring_position(ring: RingNetwork, edge: str, front_m: float) -> float:
    """The ring position [m] of a vehicle's back from its edge and front position."""
    a, b = ring.edge_lengths_m
    offset = 0.0 if edge == RING_EDGES[0] else (ring.length_m + a - b) / 2.0
    return (offset + front_m - VEHICLE_LENGTH_M) % ring.length_m


@dataclass(frozen=True)
class LeaderPreview:
    """The leader preview v_L[0..N] (module docstring)."""

    horizon: int
    kind: str
    speed_limit_mps: float

    def __call__(self, speed_mps: float, accel_mps2: float) -> np.ndarray:
        ramp = np.arange(self.horizon + 1) * DT_S
        slope = accel_mps2 if self.kind == "accel" else 0.0
        return np.clip(speed_mps + slope * ramp, 0.0, self.speed_limit_mps)


def decide_and_apply(veh: Any, vid: str, follower: Follower, state: np.ndarray,
                     lead: tuple[float, float], behind: np.ndarray, preview: LeaderPreview,
                     *, by_speed: bool = False) -> tuple[float, float, Decision, float]:
    """One AV's decision from its ``state`` and its leader's (speed, acceleration), applied to
    SUMO (module docstring): (the new acceleration state of its lagged model, the decision's
    time [s], the decision, the speed it commands for the next step [m/s]). ``by_speed``:
    command that speed with ``setSpeed``, which SUMO caps by the checks the vehicle's speed
    mode keeps (``open_road``), instead of ``setAcceleration``, which it does not."""
    lead_v, lead_a = lead
    td = time.perf_counter()
    decision = follower.decide(state, Ahead(lead_v, preview(lead_v, lead_a)), behind)
    spent = time.perf_counter() - td
    nxt, _ = follower.advance(state, decision.u_mps2, lead_v, DT_S)
    v_next = max(float(nxt[1]), 0.0)
    if by_speed:
        veh.setSpeed(vid, v_next)
    else:
        veh.setAcceleration(vid, (v_next - float(state[1])) / DT_S, DT_S)
    return float(nxt[2]), spent, decision, v_next


def _control(veh: Any, out: SimTrace, k: int, j: int, slot: int, vid: str,
             follower: Follower, accel_state_mps2: float, preview: LeaderPreview) -> float:
    """One AV's decision at step k on the ring; returns its model's new acceleration state."""
    n = out.speed_mps.shape[1]
    lead, back = (slot + 1) % n, (slot - 1) % n
    state = np.array([out.gap_m[k, slot], out.speed_mps[k, slot], accel_state_mps2])
    behind = np.array([out.gap_m[k, back], out.speed_mps[k, back], out.accel_mps2[k, back]])
    a_next, out.decision_s[k, j], decision, _ = decide_and_apply(
        veh, vid, follower, state, (float(out.speed_mps[k, lead]),
                                    float(out.accel_mps2[k, lead])), behind, preview)
    if decision.fallback:
        out.fallbacks[decision.fallback] = out.fallbacks.get(decision.fallback, 0) + 1
    if out.plans is not None and decision.plan_speed_mps is not None:
        out.plans[(vid, k)] = np.asarray(decision.plan_speed_mps, dtype=float)
    return a_next


def simulate(job: SumoJob) -> SimTrace:
    """Run ``job`` in this process's libsumo (module docstring)."""
    sumo = import_libsumo()
    veh = sumo.vehicle
    ids = job.vehicle_ids
    n, steps = job.n_vehicles, job.steps
    model = LongitudinalModel()
    avs = [(slot, ids[slot], make_av(job, model)) for slot in job.av_slots]
    a_model = {slot: 0.0 for slot in job.av_slots}
    shape = (steps + 1, n)
    out = SimTrace(t_s=np.arange(steps + 1) * DT_S, speed_mps=np.zeros(shape),
                   accel_mps2=np.zeros(shape), gap_m=np.zeros(shape),
                   odometer_m=np.zeros(shape), fuel_mg_s=np.zeros(shape),
                   decision_s=np.full((steps + 1, len(avs)), np.nan),
                   plans={} if job.record_dir else None)
    preview = LeaderPreview(model.horizon, job.preview, job.network.speed_limit_mps)
    engage_k = int(round(job.engage_s / DT_S))
    t_start = time.perf_counter()
    sumo_s = ctrl_s = 0.0
    with tempfile.TemporaryDirectory(prefix="socialav-sumo-") as tmp:
        routes, ssm_file = Path(tmp) / "ring.rou.xml", Path(tmp) / "ssm.xml"
        routes.write_text(routes_xml(job))
        sumo.start(sumo_args(job, routes, ssm_file))
        try:
            t0 = time.perf_counter()
            sumo.simulationStep()
            if veh.getIDCount() != n:
                raise RuntimeError(f"SUMO inserted {veh.getIDCount()} of {n} vehicles: the "
                                   "ring is too short for them")
            min_gap = np.array([veh.getMinGap(v) for v in ids])
            out.start_m = np.array([_ring_position(job.network, veh.getRoadID(v),
                                                   veh.getLanePosition(v)) for v in ids])
            avset = set(job.av_ids)
            colliding: set[tuple[str, str]] = set()
            out.emission_class = veh.getEmissionClass(ids[0])
            for k in range(steps + 1):
                for i, vid in enumerate(ids):
                    out.speed_mps[k, i] = veh.getSpeed(vid)
                    out.accel_mps2[k, i] = veh.getAcceleration(vid)
                    out.odometer_m[k, i] = veh.getDistance(vid)
                    out.fuel_mg_s[k, i] = veh.getFuelConsumption(vid)
                    leader = veh.getLeader(vid, LEADER_SEARCH_M)
                    out.gap_m[k, i] = (leader[1] + min_gap[i]) if leader and leader[0] else \
                        math.nan
                if k == steps:
                    break
                t1 = time.perf_counter()
                sumo_s += t1 - t0
                if k == engage_k:
                    for slot, vid, _ in avs:
                        veh.setSpeedMode(vid, 32)
                        a_model[slot] = float(out.accel_mps2[k, slot])
                if k >= engage_k:
                    for j, (slot, vid, follower) in enumerate(avs):
                        a_model[slot] = _control(veh, out, k, j, slot, vid, follower,
                                                 a_model[slot], preview)
                t0 = time.perf_counter()
                ctrl_s += t0 - t1
                sumo.simulationStep()
                pairs = {(c.collider, c.victim) for c in sumo.simulation.getCollisions()}
                for collider, victim in pairs - colliding:
                    out.collisions += 1
                    out.av_collisions += int(collider in avset or victim in avset)
                colliding = pairs
                out.teleports += sumo.simulation.getStartingTeleportNumber()
        finally:
            sumo.close()
        out.ssm_xml = ssm_file.read_text() if job.ssm and ssm_file.exists() else None
    out.beliefs = {vid: list(f.beliefs) for _, vid, f in avs
                   if isinstance(f, AdaptiveAVFollower)}
    out.wall_s = time.perf_counter() - t_start
    out.sumo_s, out.controller_s = sumo_s, ctrl_s
    return out
