"""SUMO networks built with ``netconvert`` from plain node and edge XML (no files by hand),
and the check that SUMO is installed (the ``socialav[sumo]`` extra).

The ring (``build_ring``): one lane, two half-circle edges ``ring_a`` (bottom -> top) and
``ring_b`` (top -> bottom) of radius L / (2 pi) for a nominal length L, the lane on the
edges' line (``spreadType="center"``; netconvert's default puts it 1.6 m to the right, outside
the circle, and a nominal 230 m ring comes out 239.7 m long). netconvert adds the junctions'
internal lanes (0.1 m each here): ``RingNetwork.length_m`` is the sum of the lengths of every
lane it wrote, internal lanes included, read back from the ``.net.xml`` (230.11 m for 230 m);
that is the length the runs report (``ring_length_m``) and use for positions and spacing.
"""

from __future__ import annotations

import math
import os
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError

INSTALL_HINT = "SUMO is not installed: pip install 'socialav[sumo]'"
RING_EDGES = ("ring_a", "ring_b")
# Points per half circle of the edges' shapes (netconvert interpolates between them).
RING_SHAPE_POINTS = 32
NETCONVERT_TIMEOUT_S = 60.0


def sumo_home() -> Path:
    """SUMO's home folder (the ``eclipse-sumo`` wheel); InputError naming the extra when SUMO
    is not installed."""
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError:
        raise InputError(INSTALL_HINT) from None
    return Path(sumo.SUMO_HOME)


def require_sumo() -> None:
    """InputError with the install hint unless both ``eclipse-sumo`` and ``libsumo`` import."""
    sumo_home()
    import importlib.util

    if importlib.util.find_spec("libsumo") is None:
        raise InputError(INSTALL_HINT)


def netconvert_path() -> Path:
    """The ``netconvert`` executable of the installed SUMO."""
    exe = sumo_home() / "bin" / ("netconvert.exe" if os.name == "nt" else "netconvert")
    if not exe.exists():
        raise InputError(f"{INSTALL_HINT} (no netconvert at {exe})")
    return exe


@dataclass(frozen=True)
class RingNetwork:
    """A built ring: the ``.net.xml`` and its text (``net_xml``: a run writes it into its own
    folder, so a job runs wherever its process is, a Ray node included), the nominal and the
    built length [m] (module docstring), the speed limit [m/s] and each edge's lane length [m]
    (``RING_EDGES``)."""

    net_file: Path
    nominal_length_m: float
    length_m: float
    speed_limit_mps: float
    edge_lengths_m: tuple[float, float]
    net_xml: str = field(default="", repr=False)

    def edge_position(self, ring_position_m: float) -> tuple[str, float]:
        """(edge, position on it [m]) of a point ``ring_position_m`` along the ring from the
        start of ``ring_a`` (positions inside a junction move to the next edge's start)."""
        a, b = self.edge_lengths_m
        x = ring_position_m % self.length_m
        if x < a:
            return RING_EDGES[0], x
        internal = (self.length_m - a - b) / 2.0
        x -= a + internal
        if x < 0:
            return RING_EDGES[1], 0.0
        if x < b:
            return RING_EDGES[1], x
        return RING_EDGES[0], 0.0


def _ring_xml(length_m: float, speed_limit_mps: float) -> tuple[str, str]:
    r = length_m / (2.0 * math.pi)
    nodes = ('<nodes>\n'
             f'  <node id="bottom" x="0" y="{-r:.6f}"/>\n'
             f'  <node id="top" x="0" y="{r:.6f}"/>\n'
             '</nodes>\n')

    def half(start: float) -> str:
        pts = [start + math.pi * k / RING_SHAPE_POINTS for k in range(RING_SHAPE_POINTS + 1)]
        return " ".join(f"{r * math.cos(t):.6f},{r * math.sin(t):.6f}" for t in pts)

    edges = ('<edges>\n'
             f'  <edge id="{RING_EDGES[0]}" from="bottom" to="top" numLanes="1" '
             f'spreadType="center" speed="{speed_limit_mps}" shape="{half(-math.pi / 2)}"/>\n'
             f'  <edge id="{RING_EDGES[1]}" from="top" to="bottom" numLanes="1" '
             f'spreadType="center" speed="{speed_limit_mps}" shape="{half(math.pi / 2)}"/>\n'
             '</edges>\n')
    return nodes, edges


def lane_lengths(net_file: Path) -> dict[str, float]:
    """Every lane of a ``.net.xml`` (internal lanes included) -> its length [m]."""
    root = ET.parse(net_file).getroot()
    return {lane.get("id", ""): float(lane.get("length", "nan"))
            for edge in root.iter("edge") for lane in edge.iter("lane")}


def netconvert(folder: Path, stem: str, nodes: str, edges: str) -> Path:
    """``folder / STEM.net.xml`` built by netconvert from plain node and edge XML (written
    beside it as ``STEM.nod.xml`` and ``STEM.edg.xml``); RuntimeError with netconvert's last
    line when it fails."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{stem}.nod.xml").write_text(nodes)
    (folder / f"{stem}.edg.xml").write_text(edges)
    net = folder / f"{stem}.net.xml"
    cmd = [str(netconvert_path()), "--node-files", str(folder / f"{stem}.nod.xml"),
           "--edge-files", str(folder / f"{stem}.edg.xml"), "--output-file", str(net),
           "--no-turnarounds", "true", "--no-warnings", "true"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=NETCONVERT_TIMEOUT_S,
                          check=False)
    if done.returncode != 0 or not net.exists():
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"netconvert failed ({done.returncode}): {tail[0]}")
    return net


def build_ring(folder: Path, length_m: float, speed_limit_mps: float) -> RingNetwork:
    """The one-lane ring of nominal length ``length_m`` [m] and speed limit
    ``speed_limit_mps`` [m/s], written into ``folder`` with netconvert (module docstring)."""
    if not (math.isfinite(length_m) and length_m >= 50.0):
        raise InputError(f"--ring-length-m must be at least 50 m, got {length_m!r}")
    net = netconvert(folder, "ring", *_ring_xml(length_m, speed_limit_mps))
    lanes = lane_lengths(net)
    edge_lengths = tuple(lanes[f"{e}_0"] for e in RING_EDGES)
    return RingNetwork(net_file=net, nominal_length_m=float(length_m),
                       length_m=float(sum(lanes.values())), speed_limit_mps=speed_limit_mps,
                       edge_lengths_m=(edge_lengths[0], edge_lengths[1]),
                       net_xml=net.read_text())
