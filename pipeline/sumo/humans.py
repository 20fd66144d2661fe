"""The humans of a SUMO run: SUMO's own car-following models as ``vType`` records.

``--human NAME`` or ``NAME:key=value,...`` (``parse_human``), NAME one of:

- ``idm`` (default): SUMO's IDM with the parameters of flow's ring benchmark (flow-project/flow,
  ``examples/exp_configs/non_rl/ring.py``: accel 1 m/s^2, decel 1.5 m/s^2, tau 1 s, minGap 2 m,
  delta 4). With these it forms stop-and-go waves on 22 vehicles / 230 m (speed std 1.33 m/s
  after 300 s, ../shared/TOOLS.md); SUMO's default IDM vType forms none.
- ``krauss``: SUMO's default Krauss (accel 2.6, decel 4.5, sigma 0.5, tau 1, minGap 2.5)
  with ``sigmaStep="1"``: its dawdling is then drawn once a second instead of every 0.1 s
  step, and it forms waves (1.1 m/s on 260 m); with SUMO's default it forms none.
- ``eidm``: SUMO's Extended IDM with the IDM parameters above (its other parameters SUMO's).

The ``key=value`` overrides take SUMO's ``vType`` attribute names (``HUMAN_KEYS``); an
unknown key is an error. Every human has SUMO's default length 5 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

import numpy as np

from ..errors import InputError

VEHICLE_LENGTH_M = 5.0

HUMAN_DEFAULTS: dict[str, dict[str, str]] = {
    "idm": {"carFollowModel": "IDM", "accel": "1.0", "decel": "1.5", "tau": "1.0",
            "minGap": "2.0", "delta": "4"},
    "krauss": {"carFollowModel": "Krauss", "accel": "2.6", "decel": "4.5", "sigma": "0.5",
               "tau": "1.0", "minGap": "2.5", "sigmaStep": "1"},
    "eidm": {"carFollowModel": "EIDM", "accel": "1.0", "decel": "1.5", "tau": "1.0",
             "minGap": "2.0", "delta": "4"},
}
HUMAN_KEYS = ("accel", "decel", "emergencyDecel", "tau", "minGap", "delta", "sigma",
              "sigmaStep", "speedFactor", "speedDev", "maxSpeed", "stepping")


@dataclass(frozen=True)
class HumanDriver:
    """A SUMO human: its model's ``name`` (``idm``, ``krauss``, ``eidm``), the ``vType``
    attributes it runs with (SUMO's names and units: m, s, m/s, m/s^2) and the spec it was
    given as."""

    name: str
    attributes: dict[str, str] = field(default_factory=dict)
    spec: str = ""

    @property
    def model(self) -> str:
        return self.attributes["carFollowModel"]

    def float_attr(self, key: str, default: float) -> float:
        value = self.attributes.get(key)
        return default if value is None else float(value)

    @property
    def min_gap_m(self) -> float:
        return self.float_attr("minGap", 2.5)

    def vtype_xml(self, type_id: str, color: str) -> str:
        """The ``<vType>`` element of this human under ``type_id``."""
        attrs = {"id": type_id, "length": str(VEHICLE_LENGTH_M), "color": color,
                 **self.attributes}
        return "<vType " + " ".join(f"{k}={quoteattr(v)}" for k, v in attrs.items()) + "/>"

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "spec": self.spec, "attributes": dict(self.attributes)}


def parse_human(spec: str) -> HumanDriver:
    """``idm`` | ``krauss`` | ``eidm``, optionally ``:key=value,...`` (module docstring);
    InputError (one line) for an unknown name or key or a value that is not a finite number."""
    text = spec.strip()
    name, _, rest = text.partition(":")
    name = name.strip().lower()
    if name not in HUMAN_DEFAULTS:
        raise InputError(f"--human: unknown human model {spec!r}: use one of "
                         f"{', '.join(HUMAN_DEFAULTS)}, optionally NAME:key=value,... "
                         f"(keys {', '.join(HUMAN_KEYS)})")
    attrs = dict(HUMAN_DEFAULTS[name])
    for item in (p.strip() for p in rest.split(",") if rest.strip()):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or key not in HUMAN_KEYS:
            raise InputError(f"--human: {item!r} in {spec!r} is not key=value with a key of "
                             f"{', '.join(HUMAN_KEYS)}")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not math.isfinite(number) or number < 0:
            raise InputError(f"--human: {key}={value!r} in {spec!r} must be a finite number "
                             f">= 0")
        attrs[key] = value
    return HumanDriver(name=name, attributes=attrs, spec=text)


def uniform_equilibrium_speed(human: HumanDriver, gap_m: float, speed_limit_mps: float
                              ) -> float:
    """The speed [m/s] at which every human keeps the bumper gap ``gap_m`` in steady state
    (a ring with uniform spacing): IDM and EIDM, s0 + v T = gap sqrt(1 - (v / v0)^delta)
    (by bisection, v0 = the speed limit times the speed factor); Krauss, v = (gap - minGap) /
    tau (its safe speed at equal speeds). Capped to [0, the speed limit]."""
    tau = human.float_attr("tau", 1.0)
    s0 = human.min_gap_m
    v0 = speed_limit_mps * human.float_attr("speedFactor", 1.0)
    if human.model == "Krauss":
        return min(max((gap_m - s0) / tau, 0.0), speed_limit_mps)
    delta = human.float_attr("delta", 4.0)
    if gap_m <= s0:
        return 0.0

    def excess(v: float) -> float:
        return gap_m * math.sqrt(max(1.0 - (v / v0) ** delta, 0.0)) - (s0 + v * tau)

    lo, hi = 0.0, v0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if excess(mid) > 0:
            lo = mid
        else:
            hi = mid
    return min(lo, speed_limit_mps)


def critical_speed(human: HumanDriver, speed_limit_mps: float) -> float:
    """The speed [m/s] of the humans' largest steady-state flow v / (gap_e(v) + length) on one
    lane (the road's capacity): IDM and EIDM with gap_e(v) = (s0 + v T) / sqrt(1 - (v /
    v0)^delta), Krauss with gap_e = minGap + v tau (largest at the speed limit). On a 1 cm/s
    grid; the speed limit when the flow grows all the way to it."""
    tau, s0 = human.float_attr("tau", 1.0), human.min_gap_m
    v0 = speed_limit_mps * human.float_attr("speedFactor", 1.0)
    v = np.arange(0.01, min(v0, speed_limit_mps), 0.01)
    if v.size == 0:
        return speed_limit_mps
    if human.model == "Krauss":
        gap = s0 + v * tau
    else:
        delta = human.float_attr("delta", 4.0)
        gap = (s0 + v * tau) / np.sqrt(np.maximum(1.0 - (v / v0) ** delta, 1e-12))
    return float(v[int(np.argmax(v / (gap + VEHICLE_LENGTH_M)))])
