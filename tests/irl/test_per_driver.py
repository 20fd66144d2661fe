"""Per-driver fits (irl.per_driver, irl.per_driver_report) on shared real I-80 pairs: the
halves, the fit alone never worse than its pooled start, the MAP fit pulled to the pooled fit by
its prior (a tight prior keeps it there, a loose one lets it fit the first half), and the
study's second-half figures scored on the second halves, each model against its like."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from socialav.controllers.params import HumanWeights
from socialav.irl.demos import EventSamples
from socialav.irl.error_figures import error_figures
from socialav.irl.idm_calibration import simulate_idm
from socialav.irl.per_driver import (
    PerDriverOptions,
    PooledHuman,
    driver_replay,
    fit_driver,
    split_halves,
)
from socialav.irl.per_driver_report import AGAINST, per_driver_study
from socialav.irl.replay import ReplayOptions
from socialav.pipeline.ingest import ingest
from socialav.pipeline.store import Store

I80_PAIRS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ngsim" / "i80-pairs"
# The max-entropy fit of the 100 training pairs (bench/irl.py), rounded: w, tau_H, d_s.
POOLED = PooledHuman(weights=HumanWeights.from_array(np.array([1.80, 0.02, 0.24, 0.059])),
                     tau_h_s=1.53, ds_m=1.98, replay=ReplayOptions())
FAST = PerDriverOptions(fit_steps=80, eval_steps=80, max_nfev=4)


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory) -> list[EventSamples]:
    if not (I80_PAIRS / "manifest.csv").exists():
        pytest.skip(f"real I-80 pairs not found at {I80_PAIRS}")
    db = Path(tmp_path_factory.mktemp("i80")) / "i80.duckdb"
    ingest([I80_PAIRS], db=db)
    with Store(db, read_only=True) as store:
        return store.load_events([4, 37, 81, 90])


def test_halves_split_at_the_middle_sample(pairs: list[EventSamples]) -> None:
    e = pairs[0]
    first, second = split_halves(e)
    half = len(e) // 2
    assert len(first) == half and len(second) == len(e) - half
    assert second.gap_m[0] == e.gap_m[half] and second.speed_mps[0] == e.speed_mps[half]
    assert first.gap_m[-1] == e.gap_m[half - 1]


def test_driver_factor_moves_the_bound_or_the_desired_speed() -> None:
    assert driver_replay(POOLED, 1.5).speed_limit_scale == 1.5          # paper's structure
    road = PooledHuman(POOLED.weights, 1.5, 2.0, ReplayOptions(speed_bound="road"))
    r = driver_replay(road, 1.5)
    assert r.speed_limit_scale == 1.0 and r.desired_speed_scale == 1.5


def test_fit_alone_is_never_worse_and_the_prior_pulls_to_the_pool(
        pairs: list[EventSamples]) -> None:
    first, _ = split_halves(pairs[1])
    alone, start, final = fit_driver(first, POOLED, FAST, "alone")
    assert final <= start
    assert final < 0.9 * start               # a driver is not the pool: the fit moves
    tight = PerDriverOptions(fit_steps=80, max_nfev=4, prior_log_sd=1e-4, prior_ds_sd_m=1e-4)
    held, _, held_mse = fit_driver(first, POOLED, tight, "map", sigma_m=np.sqrt(start))
    assert held.tau_h_s == pytest.approx(POOLED.tau_h_s, rel=1e-3)
    assert held.ds_m == pytest.approx(POOLED.ds_m, abs=1e-3)
    assert held.speed_factor == pytest.approx(1.0, abs=1e-3)
    loose = PerDriverOptions(fit_steps=80, max_nfev=4, prior_log_sd=1e3, prior_ds_sd_m=1e3)
    free, _, free_mse = fit_driver(first, POOLED, loose, "map", sigma_m=np.sqrt(start))
    assert free_mse < 0.9 * held_mse         # a loose prior lets the first half be fitted
    assert abs(free.tau_h_s - held.tau_h_s) + abs(free.ds_m - held.ds_m) > 0.01
    assert held.weights.acceleration == free.weights.acceleration == POOLED.weights.acceleration


def test_study_scores_every_model_on_the_second_halves(pairs: list[EventSamples]) -> None:
    drivers = [f"driver {i}" for i in range(len(pairs))]
    report = per_driver_study(pairs, drivers, options=FAST)
    d = report.as_dict()
    assert d["n_events"] == 4 and d["n_drivers"] == 4
    assert set(d["models"]) == {"pooled", "alone", "map", "idm", "pooled_idm"}
    for f, e in zip(report.fits, pairs, strict=True):
        _, second = split_halves(e)
        second = second.head(FAST.eval_steps + 1)
        assert all(x.n_samples == len(second) for x in f.second_half.values())
        # the per-driver IDM's figure is its replay of the second half, from the half's state
        idm = simulate_idm(f.idm, [second])[0]
        expect = error_figures(idm.gap_m, second.gap_m, idm.speed_mps, second.speed_mps)
        assert f.second_half["idm"].spacing_rmse_m == pytest.approx(expect.spacing_rmse_m)
        assert f.idm != report.pooled_idm
        assert f.n_fit_samples == FAST.fit_steps + 1
    for model, like in AGAINST.items():
        m = d["models"][model]
        assert m["against"] == like
        assert m["ratio_spacing_rmse"] == pytest.approx(
            m["spacing_rmse_m"] / d["models"][like]["spacing_rmse_m"])
    assert d["sigma_e_m"] > 0


def test_study_refuses_an_extrapolated_preview(pairs: list[EventSamples]) -> None:
    from socialav.irl.human_model import HumanFitOptions
    with pytest.raises(ValueError, match="perfect preview"):
        per_driver_study(pairs, ["a", "b", "c", "d"],
                         HumanFitOptions(replay=ReplayOptions(preview="constant-speed")), FAST)
