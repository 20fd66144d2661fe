"""The paper's tables and figures from the stored runs (``runs``, ``run_metrics``, ``run_steps``).

``write_report(db, out_dir)`` writes into ``out_dir``:

- ``table2.csv``: Table II, the commute scenario: AV-PV and HV0-AV mean gap and mean time
  headway, egoistic (phi = 0) vs prosocial (phi = pi/4), and the % difference
  100 (prosocial - egoistic) / egoistic.
- ``fig3_speed.png`` and ``fig4_gap.png``: speed (PV, AV, HV0) and gap (AV, HV0) profiles of the
  commute, egoistic vs prosocial.
- ``fig5.csv`` and ``fig5_traffic.png``: the traffic mean gap and time headway (means over AV,
  HV0, HV1-HV3) per SVO angle, for the commute and, where there are NGSIM runs, the mean over
  the NGSIM leaders that were run at that angle.
- ``table3.csv`` and ``table3_events.csv``: Table III over the NGSIM leaders (scenarios named
  ``ngsim:<event_id>``) run at both phi = 0 and phi = pi/4: the mean traffic gap and headway of
  each, the mean % difference, a paired Wilcoxon signed-rank test (two-sided, on prosocial -
  egoistic) and a percentile bootstrap 95% CI of the % difference of the means (leaders resampled
  with replacement; the generator is passed in, seeded by default).
- ``report.md``: all tables in Markdown, with a line for each table that has no data.

A report covers ONE sweep (one ``evaluate``: ``sweeps`` / ``runs.sweep_id``), the newest unless
``sweep_id`` names one, and never pairs runs of different sweeps (so never of different fits or
step limits). ``report.md`` opens with what the sweep was: its id, fit id and the human model's
weights, the AV's and HV0's models, the step limit, the engine, and where its NGSIM leaders came
from (the ingested source files of their events). Angles are matched to 1e-6 rad.

The folder holds only what this report wrote: the files a report owns (``REPORT_FILES``) that
this report does not write are removed; other files in the folder are left alone. Missing data
never raises: the table says what is missing. p-values are printed in scientific notation and
the per-leader rows of Table III are sorted by event id (numerically).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import InputError
from .progress import Progress, no_progress
from .store import Store

EGOISTIC = 0.0
PROSOCIAL = math.pi / 4
ANGLE_TOL = 1e-6
COMMUTE = "commute"
FOLLOWERS = ("AV", "HV0", "HV1", "HV2", "HV3")
DEFAULT_SEED = 20240413
DEFAULT_N_BOOT = 5000
# Every file a report may write; the ones a report does not write this time are removed.
REPORT_FILES = ("report.md", "table2.csv", "fig3_speed.png", "fig4_gap.png", "fig5.csv",
                "fig5_traffic.png", "table3.csv", "table3_events.csv")


@dataclass(frozen=True)
class ReportOutputs:
    """Where the report went and what it could not make."""

    out_dir: Path
    files: tuple[Path, ...]
    missing: tuple[str, ...]
    markdown: Path
    sweep_id: str | None = None
    removed: tuple[Path, ...] = field(default=())


def pct(new: float, base: float) -> float:
    """100 (new - base) / base (NaN when base is 0 or either is not finite)."""
    if not (math.isfinite(new) and math.isfinite(base)) or base == 0:
        return float("nan")
    return 100.0 * (new - base) / base


@dataclass(frozen=True)
class SweepInfo:
    """The ``sweeps`` row a report covers, with what it was run with."""

    sweep_id: str
    created_at: str
    fit_id: str | None
    av_model: str | None
    hv0_model: str | None
    max_steps: int | None
    engine: str | None
    n_runs: int | None
    options: dict[str, object]


def choose_sweep(store: Store, sweep_id: str | None = None) -> SweepInfo | None:
    """The sweep ``sweep_id`` (an InputError if there is none), or the newest; None when the
    database holds no sweep."""
    sql = ("SELECT sweep_id, created_at, fit_id, av_model, hv0_model, max_steps, engine, "
           "n_runs, options FROM sweeps")
    if sweep_id is not None:
        rows = store.con.execute(sql + " WHERE sweep_id = ?", [sweep_id]).fetchall()
        if not rows:
            known = [r[0] for r in store.con.execute(
                "SELECT sweep_id FROM sweeps ORDER BY created_at DESC LIMIT 3").fetchall()]
            raise InputError(f"--sweep: no sweep {sweep_id!r} in the database (newest: "
                             f"{', '.join(known) or 'none'})", store.path)
    else:
        rows = store.con.execute(sql + " ORDER BY created_at DESC, rowid DESC LIMIT 1"
                                 ).fetchall()
        if not rows:
            return None
    r = rows[0]
    try:
        options = json.loads(r[8]) if r[8] else {}
    except (TypeError, ValueError):
        options = {}
    return SweepInfo(sweep_id=str(r[0]), created_at=str(r[1]), fit_id=r[2], av_model=r[3],
                     hv0_model=r[4], max_steps=None if r[5] is None else int(r[5]),
                     engine=r[6], n_runs=None if r[7] is None else int(r[7]),
                     options=options if isinstance(options, dict) else {})


def sweep_runs(store: Store, sweep_id: str) -> pd.DataFrame:
    """The runs of one sweep with their traffic means, one row per (scenario, svo). A sweep
    runs each pair once; should one hold a repeat, the newest run of the pair is kept."""
    runs = store.query("""
        SELECT run_id, scenario, svo, fit_id, rrd_path, created_at FROM (
            SELECT r.*, row_number() OVER (
                PARTITION BY scenario, round(svo, 6) ORDER BY created_at DESC, rowid DESC) AS rn
            FROM runs r WHERE sweep_id = ?) WHERE rn = 1 ORDER BY scenario, svo""", [sweep_id])
    fits = {None if pd.isna(f) else str(f) for f in runs["fit_id"]}
    if len(fits) > 1:
        raise InputError(f"sweep {sweep_id} holds runs of {len(fits)} different fits "
                         f"({', '.join(sorted(str(f) for f in fits))}); refusing to pair them",
                         store.path)
    if runs.empty:
        return runs.assign(traffic_mean_gap_m=[], traffic_mean_time_headway_s=[])
    metrics = run_metrics(store, list(runs["run_id"]))
    traffic = (metrics[metrics["vehicle"].isin(FOLLOWERS)].groupby("run_id")
               [["mean_gap_m", "mean_time_headway_s"]].mean()
               .rename(columns={"mean_gap_m": "traffic_mean_gap_m",
                                "mean_time_headway_s": "traffic_mean_time_headway_s"}))
    return runs.merge(traffic, left_on="run_id", right_index=True, how="left")


def leader_sources(store: Store, runs: pd.DataFrame) -> list[str]:
    """Where the sweep's NGSIM leaders came from: per ingested source, how many leaders."""
    found = (_event_id(s) for s in runs["scenario"] if str(s).startswith("ngsim:"))
    ids = sorted({i for i in found if i is not None})
    if not ids:
        return []
    frame = store.query(
        "SELECT e.event_id, s.path, s.kind, s.sha256 FROM events e "
        "JOIN sources s USING (source_id) WHERE e.event_id IN (SELECT unnest(?::BIGINT[]))",
        [ids])
    lines = [f"{len(g)} leader(s) from `{path}` ({kind}, sha256 {str(sha)[:12]})"
             for (path, kind, sha), g in frame.groupby(["path", "kind", "sha256"])]
    unknown = len(set(ids) - set(int(e) for e in frame["event_id"]))
    if unknown:
        lines.append(f"{unknown} leader(s) whose event is no longer in the database")
    return lines


def _event_id(scenario: str) -> int | None:
    try:
        return int(str(scenario).split(":", 1)[1])
    except (IndexError, ValueError):
        return None


def run_metrics(store: Store, run_ids: list[str]) -> pd.DataFrame:
    if not run_ids:
        return pd.DataFrame(columns=["run_id", "vehicle", "mean_gap_m", "mean_time_headway_s"])
    marks = ", ".join("?" for _ in run_ids)
    return store.query(f"SELECT * FROM run_metrics WHERE run_id IN ({marks})", run_ids)


def _pick(runs: pd.DataFrame, scenario: str, svo: float) -> pd.Series | None:
    hit = runs[(runs["scenario"] == scenario) & (np.abs(runs["svo"] - svo) <= ANGLE_TOL)]
    return None if hit.empty else hit.iloc[0]


# -- Table II -------------------------------------------------------------------------------
def table2(store: Store, runs: pd.DataFrame) -> tuple[pd.DataFrame | None, str]:
    ego, pro = _pick(runs, COMMUTE, EGOISTIC), _pick(runs, COMMUTE, PROSOCIAL)
    if ego is None or pro is None:
        which = [n for n, r in (("phi = 0", ego), ("phi = pi/4", pro)) if r is None]
        return None, f"no commute run at {' and '.join(which)}"
    m = run_metrics(store, [ego["run_id"], pro["run_id"]]).set_index(["run_id", "vehicle"])
    rows = []
    for pair, vehicle in (("AV-PV", "AV"), ("HV0-AV", "HV0")):
        for label, col, unit in (("mean gap", "mean_gap_m", "m"),
                                 ("mean time headway", "mean_time_headway_s", "s")):
            e = float(m.loc[(ego["run_id"], vehicle), col])
            p = float(m.loc[(pro["run_id"], vehicle), col])
            rows.append({"pair": pair, "quantity": label, "unit": unit, "egoistic": e,
                         "prosocial": p, "difference_pct": pct(p, e)})
    return pd.DataFrame(rows), ""


# -- Fig. 3-4 -------------------------------------------------------------------------------
def _steps(store: Store, run_id: str) -> pd.DataFrame:
    return store.query("SELECT t_s, vehicle, gap_m, speed_mps FROM run_steps WHERE run_id = ? "
                       "ORDER BY vehicle, k", [run_id])


def figures_3_4(store: Store, runs: pd.DataFrame, out_dir: Path) -> tuple[list[Path], str]:
    ego, pro = _pick(runs, COMMUTE, EGOISTIC), _pick(runs, COMMUTE, PROSOCIAL)
    if ego is None or pro is None:
        return [], "no commute runs at both phi = 0 and phi = pi/4"
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = {"egoistic (phi = 0)": _steps(store, ego["run_id"]),
             "prosocial (phi = pi/4)": _steps(store, pro["run_id"])}
    files = []
    for fname, column, vehicles, ylabel in (
        ("fig3_speed.png", "speed_mps", ("PV", "AV", "HV0"), "speed (m/s)"),
        ("fig4_gap.png", "gap_m", ("AV", "HV0"), "gap to the preceding vehicle (m)"),
    ):
        fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True, sharey=True)
        for ax, (title, df) in zip(axes, steps.items(), strict=True):
            for v in vehicles:
                sel = df[df["vehicle"] == v]
                ax.plot(sel["t_s"], sel[column], label=v, lw=1.0)
            ax.set_title(f"commute, {title}")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
        axes[-1].set_xlabel("time (s)")
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files, ""


# -- Fig. 5 ---------------------------------------------------------------------------------
def fig5_table(runs: pd.DataFrame) -> pd.DataFrame | None:
    rows = []
    commute = runs[runs["scenario"] == COMMUTE]
    for _, r in commute.iterrows():
        rows.append({"scenario": COMMUTE, "svo": float(r["svo"]), "n_scenarios": 1,
                     "traffic_mean_gap_m": r["traffic_mean_gap_m"],
                     "traffic_mean_time_headway_s": r["traffic_mean_time_headway_s"]})
    ng = runs[runs["scenario"].str.startswith("ngsim:")].copy()
    if not ng.empty:
        ng["svo_key"] = ng["svo"].round(6)
        for _, g in ng.groupby("svo_key"):
            rows.append({"scenario": "ngsim (mean over leaders)", "svo": float(g["svo"].iloc[0]),
                         "n_scenarios": len(g),
                         "traffic_mean_gap_m": float(g["traffic_mean_gap_m"].mean()),
                         "traffic_mean_time_headway_s":
                             float(g["traffic_mean_time_headway_s"].mean())})
    if not rows:
        return None
    out = pd.DataFrame(rows).sort_values(["scenario", "svo"], kind="stable")
    out.insert(2, "svo_deg", np.degrees(out["svo"]))
    return out.reset_index(drop=True)


def figure5(table: pd.DataFrame, out_dir: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, g in table.groupby("scenario", sort=False):
        axes[0].plot(g["svo_deg"], g["traffic_mean_gap_m"], "o-", label=name)
        axes[1].plot(g["svo_deg"], g["traffic_mean_time_headway_s"], "o-", label=name)
    axes[0].set_ylabel("traffic mean gap (m)")
    axes[1].set_ylabel("traffic mean time headway (s)")
    for ax in axes:
        ax.set_xlabel("SVO angle phi (deg)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = out_dir / "fig5_traffic.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- Table III ------------------------------------------------------------------------------
def table3_events(runs: pd.DataFrame) -> pd.DataFrame:
    ng = runs[runs["scenario"].str.startswith("ngsim:")]
    rows = []
    for scenario, g in ng.groupby("scenario"):
        ego, pro = _pick(g, str(scenario), EGOISTIC), _pick(g, str(scenario), PROSOCIAL)
        if ego is None or pro is None:
            continue
        rows.append({
            "scenario": scenario,
            "event_id": _event_id(str(scenario)),
            "gap_egoistic_m": ego["traffic_mean_gap_m"],
            "gap_prosocial_m": pro["traffic_mean_gap_m"],
            "gap_difference_pct": pct(pro["traffic_mean_gap_m"], ego["traffic_mean_gap_m"]),
            "headway_egoistic_s": ego["traffic_mean_time_headway_s"],
            "headway_prosocial_s": pro["traffic_mean_time_headway_s"],
            "headway_difference_pct": pct(pro["traffic_mean_time_headway_s"],
                                          ego["traffic_mean_time_headway_s"]),
        })
    if not rows:
        return pd.DataFrame(rows)
    out = pd.DataFrame(rows)
    out["_key"] = out["event_id"].fillna(-1)
    out = out.sort_values(["_key", "scenario"], kind="stable").drop(columns="_key")
    out["event_id"] = out["event_id"].astype("Int64")
    return out.reset_index(drop=True)


def paired_stats(ego: np.ndarray, pro: np.ndarray, rng: np.random.Generator,
                 n_boot: int = DEFAULT_N_BOOT) -> dict[str, float]:
    """Paired summary of pro vs ego over leaders: means, % difference of the means, the
    Wilcoxon signed-rank test on pro - ego, and a percentile bootstrap 95% CI of the %."""
    from scipy.stats import bootstrap, wilcoxon

    ok = np.isfinite(ego) & np.isfinite(pro)
    ego, pro = ego[ok], pro[ok]
    n = int(ego.size)
    out = {"n": float(n), "egoistic_mean": float(np.mean(ego)) if n else float("nan"),
           "prosocial_mean": float(np.mean(pro)) if n else float("nan"),
           "difference_pct": float("nan"), "wilcoxon_statistic": float("nan"),
           "wilcoxon_p": float("nan"), "ci95_low_pct": float("nan"),
           "ci95_high_pct": float("nan")}
    if n == 0:
        return out
    out["difference_pct"] = pct(out["prosocial_mean"], out["egoistic_mean"])
    diff = pro - ego
    if n >= 2 and np.any(diff != 0):
        res = wilcoxon(pro, ego, zero_method="wilcox", alternative="two-sided")
        out["wilcoxon_statistic"] = float(res.statistic)
        out["wilcoxon_p"] = float(res.pvalue)
    if n >= 2 and np.any(diff != 0):
        def pct_of_means(p_s: np.ndarray, e_s: np.ndarray, axis: int = -1) -> np.ndarray:
            with np.errstate(divide="ignore", invalid="ignore"):
                return 100.0 * (p_s.mean(axis=axis) - e_s.mean(axis=axis)) / e_s.mean(axis=axis)

        ci = bootstrap((pro, ego), pct_of_means, paired=True, vectorized=True,
                       n_resamples=n_boot, method="percentile", confidence_level=0.95,
                       rng=rng).confidence_interval
        if math.isfinite(ci.low) and math.isfinite(ci.high):
            out["ci95_low_pct"], out["ci95_high_pct"] = float(ci.low), float(ci.high)
    return out


def table3(events: pd.DataFrame, rng: np.random.Generator, n_boot: int = DEFAULT_N_BOOT
           ) -> pd.DataFrame | None:
    if events.empty:
        return None
    rows = []
    for label, ego_col, pro_col, unit in (
        ("traffic mean gap", "gap_egoistic_m", "gap_prosocial_m", "m"),
        ("traffic mean time headway", "headway_egoistic_s", "headway_prosocial_s", "s"),
    ):
        stats = paired_stats(events[ego_col].to_numpy(float), events[pro_col].to_numpy(float),
                             rng, n_boot)
        rows.append({"quantity": label, "unit": unit, **stats})
    out = pd.DataFrame(rows)
    out["n"] = out["n"].astype(int)
    return out


# -- Markdown -------------------------------------------------------------------------------
def markdown_table(df: pd.DataFrame, digits: int = 3) -> str:
    """A Markdown table; p-values (columns ending ``_p``) in scientific notation."""
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = []
        for c in cols:
            v = row[c]
            if isinstance(v, float | np.floating):
                if not math.isfinite(float(v)):
                    cells.append("n/a")
                elif c.endswith("_p"):  # a p-value: 2.4e-07, never 0.0000
                    cells.append(f"{float(v):.2e}")
                else:
                    cells.append(f"{float(v):.{digits}f}")
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _sweep_lines(store: Store, sweep: SweepInfo, runs: pd.DataFrame) -> list[str]:
    """The opening of report.md: which sweep, and what it was run with."""
    human = sweep.options.get("human")
    weights = human.get("weights") if isinstance(human, dict) else None
    if isinstance(weights, dict) and weights:
        w = ", ".join(f"{k} {float(v):.4g}" for k, v in weights.items()
                      if isinstance(v, int | float))
        extra = [f"{k} {float(human[k]):.4g}" for k in ("tau_h_s", "ds_m")
                 if isinstance(human, dict) and isinstance(human.get(k), int | float)]
        w = ", ".join([w, *extra])
    else:
        w = "not recorded"
    steps = ("none (full profiles)" if sweep.max_steps is None else
             f"{sweep.max_steps} steps (truncated profiles: a smoke run, not a result)")
    lines = [
        f"Sweep: `{sweep.sweep_id}` (created {sweep.created_at}; {len(runs)} run(s) used of "
        f"{sweep.n_runs if sweep.n_runs is not None else '?'} stored). Other sweeps are not "
        "used: `socialav report --sweep ID` reports another one.",
        "",
        f"- fit: {sweep.fit_id or 'none (the documented default weights)'}",
        f"- human model weights: {w}",
        f"- AV's model: {sweep.av_model or 'n/a'}; HV0's model: {sweep.hv0_model or 'n/a'}",
        f"- step limit: {steps}",
        f"- engine: {sweep.engine or 'n/a'}",
    ]
    sources = leader_sources(store, runs)
    lines.append("- NGSIM leaders: " + ("; ".join(sources) if sources else "none in this sweep"))
    return [*lines, ""]


def write_report(db: Path | str, out_dir: Path | str, *, sweep_id: str | None = None,
                 rng: np.random.Generator | None = None, n_boot: int = DEFAULT_N_BOOT,
                 progress: Progress = no_progress) -> ReportOutputs:
    """Write the tables (Markdown + CSV) and figures of one sweep (default: the newest) into
    ``out_dir`` (the library side of ``socialav report``); see the module docstring."""
    db = Path(db)
    if not db.exists():
        raise InputError("database does not exist (run `socialav evaluate` first)", db)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("--out: is an existing file, not a folder", out)
    if n_boot < 1:
        raise InputError(f"--n-boot must be at least 1, got {n_boot}")
    rng = rng if rng is not None else np.random.default_rng(DEFAULT_SEED)
    files: list[Path] = []
    missing: list[str] = []
    md = ["# socialav report", "", f"Database: `{db}`. % difference = 100 (prosocial - "
          "egoistic) / egoistic.", ""]
    progress("reading runs", 0.0)
    with Store(db, read_only=True) as store:
        sweep = choose_sweep(store, sweep_id)
        if sweep is None:
            runs = sweep_runs(store, "")
            md += ["No sweep in the database (run `socialav evaluate`): nothing to report.", ""]
        else:
            runs = sweep_runs(store, sweep.sweep_id)
            md += _sweep_lines(store, sweep, runs)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--out: cannot create the folder: {exc.strerror or exc}",
                             out) from exc
        removed = tuple(out / name for name in REPORT_FILES if (out / name).exists())
        for path in removed:
            path.unlink()

        md += ["## Table II: commute, egoistic (phi = 0) vs prosocial (phi = pi/4)", ""]
        t2, why = table2(store, runs)
        if t2 is None:
            missing.append(f"Table II: {why}")
            md += [f"No data: {why}.", ""]
        else:
            files.append(out / "table2.csv")
            t2.to_csv(files[-1], index=False)
            md += [markdown_table(t2), ""]

        progress("Fig. 3-4", 0.3)
        md += ["## Fig. 3-4: commute speed and gap profiles", ""]
        figs, why = figures_3_4(store, runs, out)
        if figs:
            files += figs
            md += [f"![{p.stem}]({p.name})" for p in figs] + [""]
        else:
            missing.append(f"Fig. 3-4: {why}")
            md += [f"No data: {why}.", ""]

    md += ["## Fig. 5: traffic mean gap and time headway per SVO angle", ""]
    f5 = fig5_table(runs)
    if f5 is None:
        missing.append("Fig. 5: no commute or NGSIM runs")
        md += ["No data: no commute or NGSIM runs.", ""]
    else:
        files.append(out / "fig5.csv")
        f5.to_csv(files[-1], index=False)
        files.append(figure5(f5, out))
        md += [markdown_table(f5), "", f"![fig5]({files[-1].name})", ""]

    progress("Table III", 0.7)
    md += ["## Table III: NGSIM leaders, prosocial vs egoistic", ""]
    ev = table3_events(runs)
    t3 = table3(ev, rng, n_boot)
    if t3 is None:
        why = "no NGSIM leader (scenario ngsim:<id>) was run at both phi = 0 and phi = pi/4"
        missing.append(f"Table III: {why}")
        md += [f"No data: {why}.", ""]
    else:
        files.append(out / "table3.csv")
        t3.to_csv(files[-1], index=False)
        files.append(out / "table3_events.csv")
        ev.to_csv(files[-1], index=False)
        md += [f"Paired over {len(ev)} leaders; Wilcoxon signed-rank (two-sided) on prosocial - "
               f"egoistic; bootstrap 95% CI of the % difference of the means ({n_boot} "
               "resamples of the leaders).", "", markdown_table(t3, 4), "",
               "Per leader (by event id):", "", markdown_table(ev), ""]

    markdown = out / "report.md"
    markdown.write_text("\n".join(md))
    files.append(markdown)
    progress("report written", 1.0)
    return ReportOutputs(out_dir=out, files=tuple(files), missing=tuple(missing),
                         markdown=markdown, sweep_id=None if sweep is None else sweep.sweep_id,
                         removed=tuple(p for p in removed if p not in files))
