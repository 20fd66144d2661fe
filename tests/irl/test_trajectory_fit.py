"""The trajectory fit's scope (issue 28): ``TrajectoryFitOptions.free_weights`` moves only the
weights it names, the others keep the start's values exactly; with none named the fit moves
tau_H and d_s alone. On three shared I-80 pairs, 100 steps each."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from socialav.controllers.params import HumanWeights
from socialav.irl.demos import EventSamples
from socialav.irl.replay import ReplayOptions
from socialav.irl.trajectory_fit import TrajectoryFitOptions, fit_trajectory
from socialav.pipeline.ingest import ingest
from socialav.pipeline.store import Store

I80_PAIRS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ngsim" / "i80-pairs"
CUT = ("t_s", "gap_m", "speed_mps", "accel_mps2", "lead_speed_mps", "speed_limit_mps")
# The max-entropy fit of the 100 training pairs under the road bound, rounded.
START = HumanWeights(acceleration=1.80, desired_speed=0.02, relative_speed=0.24,
                     relative_distance=0.059)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory) -> list[EventSamples]:
    if not (I80_PAIRS / "manifest.csv").exists():
        pytest.skip(f"real I-80 pairs not found at {I80_PAIRS}")
    db = Path(tmp_path_factory.mktemp("i80")) / "i80.duckdb"
    ingest([I80_PAIRS], db=db)
    with Store(db, read_only=True) as store:
        events = store.load_events([4, 37, 81])
    return [replace(e, **{k: np.asarray(getattr(e, k))[:101] for k in CUT}) for e in events]


@pytest.mark.parametrize("free", [(), ("relative_distance",),
                                  ("desired_speed", "relative_speed", "relative_distance")])
def test_free_weights_move_and_the_others_stay(pairs: list[EventSamples],
                                               free: tuple[str, ...]) -> None:
    opts = TrajectoryFitOptions(max_steps=100, max_nfev=3, workers=1, free_weights=free)
    fit = fit_trajectory(pairs, START, 1.53, 1.98, options=opts,
                         replay=ReplayOptions(speed_bound="road"))
    start, final = START.as_dict(), fit.weights.as_dict()
    assert final["acceleration"] == start["acceleration"]       # the scale
    for name in ("desired_speed", "relative_speed", "relative_distance"):
        if name not in free:
            assert final[name] == pytest.approx(start[name], rel=1e-12), name
    assert fit.final_objective < fit.start_objective             # it did fit something
    moved = [n for n in free if abs(final[n] / start[n] - 1) > 1e-6]
    if free:
        assert moved
    else:
        assert fit.tau_h_s != pytest.approx(1.53, rel=1e-6) or \
            fit.ds_m != pytest.approx(1.98, rel=1e-6)
    doc = opts.as_dict()
    assert ("free_weights" in doc) == (len(free) < 3)


def test_bad_scopes_are_refused(pairs: list[EventSamples]) -> None:
    with pytest.raises(ValueError, match="free_weights"):
        TrajectoryFitOptions(free_weights=("acceleration",))
    with pytest.raises(ValueError, match="free_weights"):
        TrajectoryFitOptions(free_weights=("relative_distance", "relative_distance"))
    with pytest.raises(ValueError, match="nothing to fit"):
        fit_trajectory(pairs, START, 1.53, 1.98, options=TrajectoryFitOptions(
            max_steps=10, workers=1, free_weights=(), fit_tau_h=False, fit_ds=False))
