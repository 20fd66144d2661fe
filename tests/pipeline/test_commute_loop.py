"""The closed loop over the whole built-in commute: no collision, the AV within its bounds."""

from __future__ import annotations

import numpy as np
from socialav.controllers import EgoisticController, HumanParams, HumanPlanner, IDMParams
from socialav.controllers.loop import simulate
from socialav.controllers.metrics import compute_metrics
from socialav.pipeline.scenarios import commute_profile
from threadpoolctl import threadpool_limits


def test_commute_run_is_collision_free_and_within_bounds() -> None:
    pv = commute_profile()
    v_max = float(pv.max())
    av = EgoisticController(v_max_mps=v_max)
    with threadpool_limits(1):
        tr = simulate(pv, av, HumanPlanner(HumanParams(speed_limit_mps=v_max)),
                      IDMParams(desired_speed_mps=v_max))
    assert tr.n_steps == pv.shape[0] - 1
    assert np.all(tr.gap_m > 0), "a collision: some gap reached zero"
    assert tr.gap_m[:, 0].min() >= 5.0 - 1e-6          # eq. 20: d_AV >= 5 m
    assert tr.gap_m[:, 0].max() <= 45.0 + 1e-6
    assert np.all(np.abs(tr.input_mps2[:, 0]) <= 4.0 + 1e-9)
    assert np.all(np.abs(tr.accel_mps2[:, 0]) <= 3.0 + 1e-6)
    assert tr.speed_mps[:, 0].min() >= -1e-6 and tr.speed_mps[:, 0].max() <= v_max + 1e-6
    assert np.all(tr.speed_mps >= -1e-6)
    assert tr.human_status_ok.all()
    m = compute_metrics(tr)
    assert all(np.isfinite(v.mean_gap_m) and np.isfinite(v.mean_time_headway_s)
               for v in m.vehicles.values())
