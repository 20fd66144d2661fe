"""The one-lane merge: a highway with an on-ramp, built with ``netconvert`` from plain node and
edge XML, and its downstream detector.

Geometry (``MergeSettings``, the defaults after flow's merge benchmark, flow-project/flow
``examples/exp_configs/non_rl/merge.py``: one lane, 30 m/s, highway inflow 2000 veh/h):

- ``highway``: 600 m from ``main_in`` to the merge node, speed limit 30 m/s, priority 2;
- ``ramp``: 200 m, joining at 20 degrees, speed limit 20 m/s, meeting the highway at a
  ``zipper`` junction: SUMO merges the two streams in turn, the highway's vehicles opening
  gaps for the ramp's (measured, humans only, seed 0, 5 minutes: 22 of the 25 ramp vehicles
  reach the detector). A ``priority`` junction, where the ramp waits for a gap, starves it
  at this demand: none of the 25 merged;
- ``downstream``: 400 m from the merge node to ``main_out``, 30 m/s, where every vehicle
  leaves the network;
- an induction loop (SUMO's E1 detector) ``det`` on ``downstream_0`` 300 m past the merge.

Demand: 2000 veh/h on the highway and 300 veh/h on the ramp, 2300 veh/h in all, above the
merge's capacity with the default IDM humans (measured with humans only, seed 0, 5 minutes,
after a 60 s warm-up: 2040 veh/h pass the detector), so the throughput depends on how the
traffic merges. Departures are drawn per stream with headways
3600 / q times a seeded uniform factor in [0.5, 1.5] (``departures``); a vehicle that cannot
be inserted waits (SUMO's insertion queue) and is counted as backlog.

``MergeNetwork.length_m`` is the highway's and the downstream's lane lengths as built (read
back from the ``.net.xml``, internal lanes included); ``position_m`` maps a lane position to
metres along the main line from ``main_in`` (ramp vehicles: negative until they merge, as the
distance still to go to the merge node).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .network import lane_lengths, netconvert

HIGHWAY, RAMP, DOWNSTREAM = "highway", "ramp", "downstream"
DETECTOR_ID = "det"
RAMP_ANGLE_DEG = 20.0
MERGE_NODE_TYPE = "zipper"


@dataclass(frozen=True)
class MergeSettings:
    """The merge's geometry [m, m/s] and demand [veh/h] (module docstring)."""

    highway_m: float = 600.0
    ramp_m: float = 200.0
    downstream_m: float = 400.0
    detector_m: float = 300.0
    speed_limit_mps: float = 30.0
    ramp_speed_limit_mps: float = 20.0
    highway_veh_h: float = 2000.0
    ramp_veh_h: float = 300.0

    def check(self) -> None:
        for name in ("highway_m", "ramp_m", "downstream_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 50.0 <= value <= 10_000.0):
                raise InputError(f"merge: {name} must be in [50, 10000] m, got {value!r}")
        if not (0.0 < self.detector_m < self.downstream_m):
            raise InputError(f"merge: the detector ({self.detector_m} m) must lie on the "
                             f"downstream edge (0-{self.downstream_m} m)")
        for name in ("highway_veh_h", "ramp_veh_h"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 4000.0):
                raise InputError(f"--{name.replace('_', '-')} must be in [0, 4000] veh/h, "
                                 f"got {value!r}")
        if self.highway_veh_h <= 0.0:
            raise InputError("--highway-veh-h must be above 0 veh/h")

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class MergeNetwork:
    """A built merge: its ``.net.xml`` and detector file with their texts (a run writes them
    into its own folder), settings, and each edge's lane length as built [m] (module
    docstring)."""

    net_file: Path
    additional_file: Path
    settings: MergeSettings
    lane_lengths_m: dict[str, float] = field(default_factory=dict)
    net_xml: str = field(default="", repr=False)
    additional_xml: str = field(default="", repr=False)

    @property
    def speed_limit_mps(self) -> float:
        return self.settings.speed_limit_mps

    @property
    def highway_built_m(self) -> float:
        return self.lane_lengths_m[f"{HIGHWAY}_0"]

    @property
    def downstream_start_m(self) -> float:
        """Where ``downstream`` starts along the main line: the highway and the junction's
        internal lane from the highway."""
        internal = [v for k, v in self.lane_lengths_m.items() if k.startswith(":merge_")]
        return self.highway_built_m + (min(internal) if internal else 0.0)

    @property
    def length_m(self) -> float:
        return self.downstream_start_m + self.lane_lengths_m[f"{DOWNSTREAM}_0"]

    @property
    def detector_position_m(self) -> float:
        return self.downstream_start_m + self.settings.detector_m

    def position_m(self, road: str, lane_position_m: float) -> float:
        """Metres along the main line of a vehicle's front (module docstring)."""
        if road == HIGHWAY:
            return lane_position_m
        if road == DOWNSTREAM:
            return self.downstream_start_m + lane_position_m
        if road == RAMP:
            return lane_position_m - self.lane_lengths_m[f"{RAMP}_0"]
        if road.startswith(":"):                 # inside the junction
            return self.highway_built_m + lane_position_m
        return math.nan

    def info(self) -> dict[str, float]:
        """What the runs report of the network: settings and lengths as built."""
        return {**self.settings.as_dict(), "highway_built_m": self.highway_built_m,
                "ramp_built_m": self.lane_lengths_m[f"{RAMP}_0"],
                "main_line_built_m": self.length_m,
                "detector_position_m": self.detector_position_m}


def _merge_xml(s: MergeSettings) -> tuple[str, str]:
    angle = math.radians(RAMP_ANGLE_DEG)
    rx, ry = s.highway_m - s.ramp_m * math.cos(angle), -s.ramp_m * math.sin(angle)
    nodes = ('<nodes>\n'
             '  <node id="main_in" x="0" y="0"/>\n'
             f'  <node id="merge" x="{s.highway_m:.3f}" y="0" type="{MERGE_NODE_TYPE}"/>\n'
             f'  <node id="main_out" x="{s.highway_m + s.downstream_m:.3f}" y="0"/>\n'
             f'  <node id="ramp_in" x="{rx:.3f}" y="{ry:.3f}"/>\n'
             '</nodes>\n')
    edges = ('<edges>\n'
             f'  <edge id="{HIGHWAY}" from="main_in" to="merge" numLanes="1" priority="2" '
             f'spreadType="center" speed="{s.speed_limit_mps}"/>\n'
             f'  <edge id="{RAMP}" from="ramp_in" to="merge" numLanes="1" priority="1" '
             f'spreadType="center" speed="{s.ramp_speed_limit_mps}"/>\n'
             f'  <edge id="{DOWNSTREAM}" from="merge" to="main_out" numLanes="1" priority="2" '
             f'spreadType="center" speed="{s.speed_limit_mps}"/>\n'
             '</edges>\n')
    return nodes, edges


def build_merge(folder: Path, settings: MergeSettings) -> MergeNetwork:
    """The merge of ``settings``, written into ``folder`` with netconvert, and its detector."""
    settings.check()
    net = netconvert(folder, "merge", *_merge_xml(settings))
    additional = folder / "merge.add.xml"
    additional.write_text(
        f'<additional>\n  <inductionLoop id="{DETECTOR_ID}" lane="{DOWNSTREAM}_0" '
        f'pos="{settings.detector_m}" period="3600" file="NUL"/>\n</additional>\n')
    return MergeNetwork(net_file=net, additional_file=additional, settings=settings,
                        lane_lengths_m=lane_lengths(net), net_xml=net.read_text(),
                        additional_xml=additional.read_text())


def departures(rate_veh_h: float, duration_s: float, rng: np.random.Generator) -> np.ndarray:
    """Departure times [s] of one stream over ``duration_s`` (module docstring)."""
    if rate_veh_h <= 0.0:
        return np.zeros(0)
    mean = 3600.0 / rate_veh_h
    n = int(duration_s / mean * 1.6) + 2
    times = np.cumsum(mean * rng.uniform(0.5, 1.5, n)) - mean * rng.uniform(0.0, 1.0)
    times = times[(times >= 0.0) & (times < duration_s)]
    return np.round(times, 1)
