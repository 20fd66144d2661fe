"""`socialav validate` on the shared I-80 pairs: a fit judged on events it was not fitted on."""

from __future__ import annotations

import json
from pathlib import Path

from socialav.pipeline.cli import app
from socialav.pipeline.ingest import ingest
from socialav.pipeline.store import Store
from typer.testing import CliRunner


def test_validate_a_fit_on_other_i80_events(i80_pairs: Path, tmp_path: Path) -> None:
    db = tmp_path / "i80.duckdb"
    ingest([i80_pairs], db=db)
    runner = CliRunner()
    fit = runner.invoke(app, ["fit-irl", "--db", str(db), "--events", "split = 'train'",
                              "--max-replay-steps", "1", "--json"])
    assert fit.exit_code == 0, fit.stderr
    doc = json.loads(fit.stdout)
    assert doc["ds_estimated"] and 0.5 <= doc["ds_m"] < 5.0  # p1 of the I-80 gaps, ~2 m
    with Store(db, read_only=True) as store:
        test_ids = [int(e) for e in store.list_events("split = 'test'")["event_id"]][:2]
        before = store.fingerprint()
    where = f"event_id IN ({test_ids[0]}, {test_ids[1]})"
    out = runner.invoke(app, ["validate", "--db", str(db), "--fit", doc["fit_id"], "--events",
                              where, "--idm-events", "split = 'train' AND event_id <= 30",
                              "--json"])
    assert out.exit_code == 0, out.stderr
    v = json.loads(out.stdout)
    assert v["fit_id"] == doc["fit_id"] and v["n_events"] == 2
    assert [e["event_id"] for e in v["per_event"]] == test_ids
    assert v["irl"]["n_samples"] == sum(e["n_samples"] for e in v["per_event"])
    for e in v["per_event"]:
        assert e["irl"]["min_gap_m"] > 0.0 and e["idm"]["min_gap_m"] > 0.0
        assert 0.0 < e["irl"]["nrmse"] < 1.5 and 0.0 < e["idm"]["nrmse"] < 1.5
    with Store(db, read_only=True) as store:
        assert store.fingerprint() == before
