"""One run on the merge (``merge_network``): SUMO's humans on the highway and the ramp, AVs
among the highway's vehicles, every 0.1 s.

Who is an AV (``MergeJob.vehicles``): the highway's vehicles in departure order, vehicle i an
AV when floor((i + 1) s + o) > floor(i s + o) for the share s and an offset o in [0, 1) drawn
from the seed: evenly spaced, round(s n) of the first n for any n, the same sequence for every
controller at one seed. Ramp vehicles are always SUMO's humans (an AV would have to merge, and
the controllers here only follow). Ids: ``avNNNN`` and ``hwNNNN`` on the highway, ``rpNNNN``
on the ramp, NNNN the vehicle's number in the run's departure order.

The steps are ``open_road.run_steps``'s (every vehicle sampled, the AVs deciding, the free
road's virtual leader and follower), with positions in metres along the main line
(``MergeNetwork.position_m``) and the detector's vehicles counted.

The merge's virtual leader (``merge_virtual_leader``, the mapping of merging vehicles onto
the main line of the merging-control literature): an AV within ``MERGE_VIEW_M`` of the merge
node also sees every ramp vehicle not yet on ``downstream`` at its distance to the node, as
if it drove on the highway; the nearest such vehicle ahead of the AV (its mapped front past
the AV's front) is a leader at gap = mapped front - AV front - vehicle length (at least
``MIN_VIRTUAL_GAP_M``), with its speed and acceleration. So the AV makes room for a vehicle
the zipper will put in front of it instead of meeting it on the downstream lane.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...controllers.model import LongitudinalModel
from ...controllers.params import HumanModel
from .control import AV_COLOR, DT_S, HUMAN_COLOR, import_libsumo, sumo_args
from .humans import VEHICLE_LENGTH_M, HumanDriver
from .merge_network import DETECTOR_ID, DOWNSTREAM, HIGHWAY, RAMP, MergeNetwork, departures
from .open_road import OpenRoad, OpenRoadTrace, VehicleSeries, run_steps

MergeTrace = OpenRoadTrace      # what a merge run records (open_road)
MERGE_VIEW_M = 150.0
MIN_VIRTUAL_GAP_M = 0.1
__all__ = ["MergeJob", "MergeTrace", "VehicleSeries", "merge_routes_xml", "simulate_merge"]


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
    adapt: bool = False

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


def merge_virtual_leader(net: MergeNetwork) -> Any:
    """The merge's ``OpenRoad.virtual_leader`` (module docstring)."""
    node, downstream = net.highway_built_m, net.downstream_start_m

    def leader(vid: str, out: OpenRoadTrace, now: dict[str, tuple[float, float]]
               ) -> tuple[float, float, float] | None:
        p_av = out.series[vid].position_m[-1]
        if not (node - MERGE_VIEW_M <= p_av < downstream):
            return None
        best: tuple[float, float, float] | None = None
        for other, (speed, accel) in now.items():
            series = out.series.get(other)
            if not other.startswith("rp") or series is None:
                continue
            p = series.position_m[-1]
            if p >= downstream:
                continue                      # on downstream: SUMO's getLeader sees it
            mapped = node + p if p < 0 else p  # the ramp's metres to the node, on the highway
            gap = mapped - p_av - VEHICLE_LENGTH_M
            if mapped > p_av and (best is None or gap < best[0]):
                best = (max(gap, MIN_VIRTUAL_GAP_M), speed, accel)
        return best

    return leader


def simulate_merge(job: MergeJob) -> MergeTrace:
    """Run ``job`` in this process's libsumo (module docstring)."""
    sumo = import_libsumo()
    net = job.network
    road = OpenRoad(position=lambda veh, vid: net.position_m(veh.getRoadID(vid),
                                                             veh.getLanePosition(vid)),
                    is_av=lambda vid: vid.startswith("av"), detector=DETECTOR_ID,
                    virtual_leader=merge_virtual_leader(net))
    out = MergeTrace()
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="socialav-merge-") as tmp:
        routes, ssm_file = Path(tmp) / "merge.rou.xml", Path(tmp) / "ssm.xml"
        routes.write_text(merge_routes_xml(job))
        additional = Path(tmp) / "merge.add.xml"
        additional.write_text(job.network.additional_xml)
        sumo.start([*sumo_args(job, routes, ssm_file), "-a", str(additional)])
        try:
            run_steps(sumo, job, road, out, engage_k=int(round(job.engage_s / DT_S)),
                      model=LongitudinalModel())
            out.backlog = len(sumo.simulation.getPendingVehicles())
        finally:
            sumo.close()
        out.ssm_xml = ssm_file.read_text() if job.ssm and ssm_file.exists() else None
    out.inserted = len(out.series)
    out.wall_s = time.perf_counter() - t_start
    return out
