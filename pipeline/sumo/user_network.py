"""A user's own SUMO network (``socialav sumo --network FILE.sumocfg``): their network, routes
and drivers, with AVs among their vehicles.

``read_user_config`` checks the file before anything runs (InputError naming it): readable
XML whose ``<configuration>`` names a ``net-file`` that exists (paths relative to the
``.sumocfg``'s folder, as SUMO reads them); the network's speed limit is the fastest lane's
(the AVs' and the controllers' v_L). The runs use SUMO's own ``-c FILE`` with socialav's
settings on top: 0.1 s steps (the controllers' dt), the run's seed, ``--end`` at the config's
begin plus the run's steps, collisions warned and counted (``--collision.action warn``, only a
real overlap), and SUMO's teleports left as the user's config has them, counted.

Who is an AV: the vehicles in the order SUMO inserts them (ties by id), vehicle i an AV when
floor((i + 1) s + o) > floor(i s + o) (s the share, o in [0, 1) from the seed), as on the
merge; an AV keeps its vType and route and SUMO's lane changes, turns red, and its speed is
the controller's from its first step (``open_road``). Every vehicle of any class counts;
the humans are the config's own vehicles (``--human`` does not apply to them: it only sets
FollowerStopper's command speed, the critical speed of that model at the network's limit).
Positions (trajectories, time-space diagram) are each vehicle's odometer along its route (a
recording draws SUMO's x, y on the network's lanes, and an AV's plan as a line along its
heading);
``throughput_veh_h`` counts the vehicles that reached the end of their route per hour after
the warm-up. A job names the user's files by their paths: a Ray cluster's nodes must see
them at the same paths.
"""

from __future__ import annotations

import math
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...controllers.model import LongitudinalModel
from ...controllers.params import HumanModel
from ..errors import InputError
from .control import DT_S, import_libsumo
from .open_road import OpenRoad, OpenRoadTrace, run_steps

AV_COLOR_RGBA = (255, 0, 0, 255)


@dataclass(frozen=True)
class UserNetwork:
    """A user's ``.sumocfg`` (resolved), its network file, begin time [s] and speed limit
    (the fastest lane's, m/s)."""

    config_file: Path
    net_file: Path
    begin_s: float
    speed_limit_mps: float

    def info(self) -> dict[str, object]:
        return {"sumocfg": str(self.config_file), "net_file": str(self.net_file),
                "begin_s": self.begin_s, "speed_limit_mps": self.speed_limit_mps}


def _value(root: ET.Element, name: str) -> str | None:
    found = root.find(f".//{name}")
    return None if found is None else found.get("value")


def read_user_config(path: Path | str) -> UserNetwork:
    """The checked ``.sumocfg`` (module docstring); InputError naming the file otherwise."""
    cfg = Path(path).expanduser().resolve()
    if not cfg.is_file():
        raise InputError("--network: no such .sumocfg file", path)
    try:
        root = ET.parse(cfg).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InputError(f"--network: not a readable SUMO configuration ({exc})", cfg) from None
    if root.tag != "configuration":
        raise InputError(f"--network: the root element is <{root.tag}>, not <configuration>",
                         cfg)
    net_value = _value(root, "net-file")
    if not net_value:
        raise InputError("--network: the configuration names no net-file", cfg)
    net = (cfg.parent / net_value).resolve()
    if not net.is_file():
        raise InputError(f"--network: its net-file {net_value!r} does not exist", cfg)
    try:
        speeds = [float(lane.get("speed", "nan")) for lane in ET.parse(net).getroot()
                  .iter("lane") if not (lane.get("id") or "").startswith(":")]
    except (ET.ParseError, OSError, ValueError) as exc:
        raise InputError(f"--network: its net-file is not readable ({exc})", net) from None
    speeds = [v for v in speeds if math.isfinite(v) and v > 0]
    if not speeds:
        raise InputError("--network: its net-file has no lane with a speed", net)
    try:
        begin = float(_value(root, "begin") or 0.0)
    except ValueError:
        raise InputError("--network: its begin time is not a number", cfg) from None
    return UserNetwork(config_file=cfg, net_file=net, begin_s=begin,
                       speed_limit_mps=max(speeds))


@dataclass(frozen=True)
class UserJob:
    """One run on a user's network, picklable (fields as ``merge_control.MergeJob``)."""

    run_id: str
    network: UserNetwork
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


def user_sumo_args(job: UserJob, ssm_file: Path) -> list[str]:
    """SUMO's command line of a run on the user's configuration (module docstring)."""
    net = job.network
    args = ["sumo", "-c", str(net.config_file), "--step-length", str(DT_S),
            "--seed", str(job.seed), "--no-step-log", "true", "--no-warnings", "true",
            "--collision.action", "warn", "--collision.mingap-factor", "0",
            "--end", str(net.begin_s + job.steps * DT_S + 1.0)]
    if job.ssm:
        args += ["--device.ssm.probability", "1", "--device.ssm.measures", "TTC DRAC",
                 "--device.ssm.thresholds", "3.0 3.0", "--device.ssm.file", str(ssm_file)]
    return args


class _AVPicker:
    """The AVs among the inserted vehicles (module docstring)."""

    def __init__(self, share: float, seed: int) -> None:
        self.share = share
        self.offset = float(np.random.default_rng([seed, 32]).uniform())
        self.count = 0
        self.avs: set[str] = set()

    def __call__(self, veh: object, departed: list[str]) -> None:
        for vid in sorted(departed):
            i = self.count
            self.count += 1
            if math.floor((i + 1) * self.share + self.offset) > math.floor(
                    i * self.share + self.offset):
                self.avs.add(vid)
                veh.setColor(vid, AV_COLOR_RGBA)  # type: ignore[attr-defined]


def simulate_user(job: UserJob) -> tuple[OpenRoadTrace, set[str]]:
    """Run ``job`` in this process's libsumo; returns the trace and the AVs' ids."""
    sumo = import_libsumo()
    picker = _AVPicker(job.av_share, job.seed)
    road = OpenRoad(position=lambda veh, vid: float(veh.getDistance(vid)),
                    is_av=lambda vid: vid in picker.avs, on_departed=picker,
                    xy=job.record_dir is not None)
    out = OpenRoadTrace()
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="socialav-user-") as tmp:
        ssm_file = Path(tmp) / "ssm.xml"
        try:
            sumo.start(user_sumo_args(job, ssm_file))
        except Exception as exc:    # libsumo's TraCIException or FatalTraCIError
            raise InputError(f"--network: SUMO cannot load it ({str(exc).strip() or exc})",
                             job.network.config_file) from None
        try:
            run_steps(sumo, job, road, out, engage_k=int(round(job.engage_s / DT_S)),
                      model=LongitudinalModel())
            out.backlog = len(sumo.simulation.getPendingVehicles())
        finally:
            sumo.close()
        out.ssm_xml = ssm_file.read_text() if job.ssm and ssm_file.exists() else None
    out.inserted = len(out.series)
    out.wall_s = time.perf_counter() - t_start
    return out, picker.avs
