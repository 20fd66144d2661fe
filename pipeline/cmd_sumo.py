"""`socialav sumo`: AV controllers inside a SUMO network among SUMO's own drivers."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from .cmd_common import (
    DbOption,
    WorkersOption,
    echo_json,
    finite_json,
    stderr_progress,
    user_errors,
)
from .evaluate import default_record_dir
from .options import check_db_path, check_workers, check_writable_folder
from .store import DEFAULT_DB
from .sumo.sweep import run_sumo_sweep


def _num(value: Any, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def _table(doc: dict) -> str:
    lines = [f"sweep {doc['sweep_id']}" + ("" if doc["stored"] else " (not stored)")]
    lines.append(f"  {'share':>6s} {'controller':17s} {'svo':>6s} {'seed':>4s} {'mean v':>7s}"
                 f" {'std v':>6s} {'veh/h':>7s} {'minTTC':>7s} {'L/100km':>8s}"
                 f" {'sumo L':>7s} {'coll':>4s} {'tele':>4s} {'wall s':>7s}")
    for run in doc["runs"]:
        m = run["metrics"]
        lines.append(
            f"  {run['av_share']:6.3f} {run['av_controller']:17s} {run['svo']:6.3f}"
            f" {run['seed']:4d} {_num(m['mean_speed_mps'], '7.2f')}"
            f" {_num(m['speed_std_mps'], '6.2f')} {_num(m['throughput_veh_h'], '7.0f')}"
            f" {_num(m['min_ttc_s'], '7.2f')} {_num(m['fuel_l_per_100km'], '8.2f')}"
            f" {_num(m['sumo_fuel_l_per_100km'], '7.2f')} {m['collisions']:4d}"
            f" {m['teleports']:4d} {_num(run['timing_s']['wall'], '7.1f')}")
    lines += [f"  recording: {run['rrd']}" for run in doc["runs"] if run.get("rrd")]
    if doc["runs"]:
        first = doc["runs"][0]
        info = first["network_info"]
        where = (f"ring {first['ring_length_m']:.2f} m, {first['n_vehicles']} vehicles"
                 if first["network"] == "ring" else
                 f"merge {info['main_line_built_m']:.0f} m, highway {info['highway_veh_h']:g} "
                 f"veh/h, ramp {info['ramp_veh_h']:g} veh/h")
        lines.append(f"  {where}, humans {first['human']['spec']}, warm-up "
                     f"{first['warmup_s']:g} s, FollowerStopper U "
                     f"{first['command_speed_mps']:.2f} m/s")
        if first["network"] == "merge":
            lines.append("  " + "; ".join(
                f"{r['av_controller']} {r['av_share']:.3f} seed {r['seed']}: "
                f"{r['metrics']['vehicles_inserted']} inserted, "
                f"{r['metrics']['insertion_backlog']} waiting" for r in doc["runs"]))
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    @app.command("sumo")
    def sumo(
        network: Annotated[str, typer.Option(
            help="ring or merge (FILE.sumocfg is planned).")] = "ring",
        vehicles: Annotated[int, typer.Option(help="Vehicles on the ring, >= 2.")] = 22,
        ring_length_m: Annotated[float, typer.Option(
            "--ring-length-m", help="The ring's nominal length [m] (the built one is "
            "reported).")] = 230.0,
        av_share: Annotated[str, typer.Option(
            "--av-share", help="AV shares in [0, 1], comma-separated (numbers or K/N): "
            "round(share N) AVs each.")] = "0,1/22",
        av_controller: Annotated[str, typer.Option(
            "--av-controller", help="stackelberg (at every --svo angle) | follower-stopper | "
            "pi-saturation | acc | cacc | idm | package.module:Class, comma-separated.")]
        = "follower-stopper,pi-saturation,stackelberg",
        svo: Annotated[str, typer.Option(
            help="The Stackelberg AV's SVO angles in [0, pi/4] rad, comma-separated.")]
        = "0,pi/4",
        av_model: Annotated[str | None, typer.Option(
            "--av-model", help="What the Stackelberg AV believes the human behind it is: "
            "default | fit:FIT_ID | weights:... (as evaluate).")] = None,
        adapt: Annotated[bool, typer.Option(
            "--adapt", help="Each Stackelberg AV learns the human behind it online, from "
            "--av-model as its prior.")]
        = False,
        human: Annotated[str, typer.Option(
            help="SUMO's humans: idm | krauss | eidm, optionally NAME:key=value,... with SUMO "
            "vType attributes.")] = "idm",
        seeds: Annotated[str, typer.Option(help="Seeds, comma-separated.")] = "0",
        steps: Annotated[int, typer.Option(help="Steps of 0.1 s per run.")] = 6000,
        warmup_s: Annotated[float | None, typer.Option(
            "--warmup-s", help="Warm-up left out of the figures [s] (default 300, or half a "
            "shorter run).")] = None,
        engine: Annotated[str, typer.Option(
            help="local (a process pool) or ray (Ray tasks; socialav[ray]).")] = "local",
        ray_address: Annotated[str | None, typer.Option(
            "--ray-address", help="An existing Ray cluster (auto, HOST:6379, "
            "ray://HOST:10001); default: a local Ray of --workers CPUs.")] = None,
        workers: WorkersOption = 0,
        record: Annotated[Path | None, typer.Option(
            help="Folder for the Rerun .rrd recordings, one per run (default: recordings/ "
            "next to the db).")] = None,
        no_record: Annotated[bool, typer.Option("--no-record", help="Write no recordings.")]
        = False,
        ssm: Annotated[bool, typer.Option(help="Run SUMO's SSM device (TTC, DRAC).")] = True,
        preview: Annotated[str, typer.Option(
            help="The AVs' preview of their leader: speed (held) | accel (its acceleration "
            "held).")] = "speed",
        engage_s: Annotated[float, typer.Option(
            "--engage-s", help="When the AVs' controllers take over [s]; before, they drive as "
            "SUMO's humans.")] = 0.0,
        jitter_m: Annotated[float, typer.Option(
            "--jitter-m", help="The seeded initial disturbance: each insertion point moves by "
            "a uniform draw in [-J, J] m.")] = 1.0,
        solver: Annotated[str, typer.Option(help="The Stackelberg AV's QP backend.")]
        = "daqp",
        highway_veh_h: Annotated[float | None, typer.Option(
            "--highway-veh-h", help="The merge's highway demand [veh/h] (default 2000).")]
        = None,
        ramp_veh_h: Annotated[float | None, typer.Option(
            "--ramp-veh-h", help="The merge's ramp demand [veh/h] (default 300).")] = None,
        db: DbOption = Path(DEFAULT_DB),
        store: Annotated[bool, typer.Option(help="Store the runs in the database.")] = True,
        as_json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")]
        = False,
    ) -> None:
        """AV controllers in a SUMO ring or merge among SUMO's own drivers."""
        with user_errors(), stderr_progress("sumo") as progress:
            check_db_path(db)
            workers = check_workers(workers)
            record_dir = None if no_record else check_writable_folder(
                record or default_record_dir(db), "--record")
            result = run_sumo_sweep(
                db, network=network, vehicles=vehicles, ring_length_m=ring_length_m,
                av_share=av_share, av_controller=av_controller, svo=svo, human=human,
                av_model=av_model, seeds=seeds, steps=steps, warmup_s=warmup_s,
                workers=workers, solver=solver, ssm=ssm, store=store, adapt=adapt,
                engine=engine, record_dir=record_dir, preview=preview,
                engage_s=engage_s, jitter_m=jitter_m, highway_veh_h=highway_veh_h,
                ramp_veh_h=ramp_veh_h, ray_address=ray_address, progress=progress)
        doc = result.to_dict()
        if as_json:
            echo_json(doc)
        else:
            typer.echo(_table(finite_json(doc)))
