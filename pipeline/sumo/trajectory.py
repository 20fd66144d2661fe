"""The trajectories a SUMO run stores (``run_steps``, one row per vehicle and second): each
vehicle's position along the road, speed, bumper gap and SUMO's acceleration every
``TRAJECTORY_EVERY`` steps, for the report's time-space diagram and ``export``.

Positions: on the ring, metres from the start of ``ring_a`` in [0, L) (where SUMO inserted
the vehicle plus its odometer, modulo the built length); on the merge, metres along the main
line from its entrance (``MergeNetwork.position_m``: ramp vehicles negative until they merge).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .control import SimTrace, SumoJob

if TYPE_CHECKING:
    from .merge_control import MergeJob, MergeTrace
    from .recording import RecordingData
    from .user_network import UserJob

TRAJECTORY_EVERY = 10   # steps of 0.1 s: one sample a second
COLUMNS = ("k", "position_m", "speed_mps", "gap_m", "accel_mps2")


def ring_trajectory(trace: SimTrace, job: SumoJob) -> dict[str, np.ndarray]:
    """Every ring vehicle's samples every ``TRAJECTORY_EVERY`` steps (module docstring)."""
    ks = np.arange(0, trace.t_s.size, TRAJECTORY_EVERY)
    n = len(job.vehicle_ids)
    position = (trace.start_m[None, :] + trace.odometer_m[ks]) % job.network.length_m
    return {"vehicle": np.repeat(np.asarray(job.vehicle_ids, dtype=object)[None, :],
                                 ks.size, axis=0).ravel(),
            "k": np.repeat(ks, n), "position_m": position.ravel(),
            "speed_mps": trace.speed_mps[ks].ravel(), "gap_m": trace.gap_m[ks].ravel(),
            "accel_mps2": trace.accel_mps2[ks].ravel()}


def merge_trajectory(trace: MergeTrace) -> dict[str, np.ndarray]:
    """Every merge vehicle's samples at the steps that are multiples of
    ``TRAJECTORY_EVERY`` (module docstring)."""
    parts: dict[str, list[np.ndarray]] = {name: [] for name in ("vehicle", *COLUMNS)}
    for vid, series in trace.series.items():
        s = series.arrays()
        keep = s["k"].astype(int) % TRAJECTORY_EVERY == 0
        parts["vehicle"].append(np.full(int(keep.sum()), vid, dtype=object))
        for name in COLUMNS:
            parts[name].append(s[name][keep])
    return {name: (np.concatenate(v) if v else np.zeros(0)) for name, v in parts.items()}


def ring_recording_data(trace: SimTrace, job: SumoJob) -> RecordingData:
    """A ring run at every step, for its recording (``recording``)."""
    from .recording import RecordingData

    steps, n = trace.t_s.size, len(job.vehicle_ids)
    slowest = np.where(np.isfinite(trace.decision_s), trace.decision_s, -1.0).max(
        axis=1, initial=-1.0)
    return RecordingData(
        k=np.repeat(np.arange(steps), n),
        vehicle=np.tile(np.asarray(job.vehicle_ids, dtype=object), steps),
        position_m=((trace.start_m[None, :] + trace.odometer_m) % job.network.length_m).ravel(),
        speed_mps=trace.speed_mps.ravel(), plans=trace.plans or {},
        step_s={int(k): float(x) for k, x in enumerate(slowest) if x >= 0.0},
        network="ring", length_m=job.network.length_m,
        speed_limit_mps=job.network.speed_limit_mps, total_m=job.network.length_m)


def merge_recording_data(trace: MergeTrace, job: MergeJob) -> RecordingData:
    """A merge run at every step, for its recording (``recording``)."""
    from .recording import RecordingData

    parts = [(vid, s.arrays()) for vid, s in trace.series.items()]
    net = job.network
    return RecordingData(
        k=np.concatenate([a["k"] for _, a in parts]).astype(int) if parts else np.zeros(0, int),
        vehicle=np.concatenate([np.full(a["k"].size, vid, dtype=object) for vid, a in parts])
        if parts else np.zeros(0, dtype=object),
        position_m=np.concatenate([a["position_m"] for _, a in parts]) if parts else np.zeros(0),
        speed_mps=np.concatenate([a["speed_mps"] for _, a in parts]) if parts else np.zeros(0),
        plans=trace.plans, step_s=trace.slowest_step_s, network="merge",
        length_m=net.highway_built_m, speed_limit_mps=net.speed_limit_mps, total_m=net.length_m)


def user_recording_data(trace: MergeTrace, job: UserJob, avs: set[str]) -> RecordingData:
    """A run on a user's network at every step, for its recording: SUMO's x, y and heading,
    the network's lanes from its ``.net.xml``; AVs are renamed ``av:<id>`` for the rings."""
    import xml.etree.ElementTree as ET

    from .recording import RecordingData

    parts = [(vid, s) for vid, s in trace.series.items() if s.xy_m]
    lanes = []
    for lane in ET.parse(job.network.net_file).getroot().iter("lane"):
        shape = lane.get("shape")
        if shape and not (lane.get("id") or "").startswith(":"):
            lanes.append(np.array([[float(c) for c in pt.split(",")[:2]]
                                   for pt in shape.split()]))
    name = {vid: (f"av:{vid}" if vid in avs else vid) for vid, _ in parts}

    def cat(values: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
        return np.concatenate(values) if values else empty

    return RecordingData(
        k=cat([np.asarray(s.k, dtype=int) for _, s in parts], np.zeros(0, int)),
        vehicle=cat([np.full(len(s.k), name[vid], dtype=object) for vid, s in parts],
                    np.zeros(0, dtype=object)),
        position_m=cat([np.asarray(s.odometer_m) for _, s in parts], np.zeros(0)),
        speed_mps=cat([np.asarray(s.speed_mps) for _, s in parts], np.zeros(0)),
        plans={(name[v], k): p for (v, k), p in trace.plans.items() if v in name},
        step_s=trace.slowest_step_s, network="user", length_m=0.0,
        speed_limit_mps=job.network.speed_limit_mps,
        xy_m=cat([np.asarray(s.xy_m, dtype=float) for _, s in parts], np.zeros((0, 2))),
        heading_deg=cat([np.asarray(s.heading_deg) for _, s in parts], np.zeros(0)),
        lanes=tuple(lanes))
