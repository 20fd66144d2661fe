"""The socialav schema: the tables of DESIGN.md's data model and the schema version.

``TABLES`` maps each table to its column definitions (DuckDB DDL), the pinned columns first.
``SCHEMA_VERSION`` is the version a database of these tables records in ``schema_meta``; a
change of ``TABLES`` raises it by one and adds the migration from the previous version
(``store.migrations.MIGRATIONS``).
"""

from __future__ import annotations

from pathlib import Path

SCHEMA_VERSION = 4
DEFAULT_DB = Path("socialav.duckdb")

# Table name -> column definitions. The pinned columns of DESIGN.md come first in each table.
TABLES: dict[str, str] = {
    "schema_meta": """
        key VARCHAR PRIMARY KEY,
        value VARCHAR NOT NULL
    """,
    "sources": """
        source_id BIGINT PRIMARY KEY,
        kind VARCHAR NOT NULL,
        path VARCHAR NOT NULL,
        sha256 VARCHAR NOT NULL UNIQUE,
        n_rows BIGINT NOT NULL,
        options JSON,
        summary JSON,
        code_version VARCHAR,
        created_at TIMESTAMPTZ NOT NULL DEFAULT current_timestamp
    """,
    "trajectories": """
        source_id BIGINT NOT NULL,
        vehicle_id BIGINT NOT NULL,
        frame BIGINT NOT NULL,
        t_s DOUBLE NOT NULL,
        lane INTEGER,
        position_m DOUBLE NOT NULL,
        speed_mps DOUBLE,
        accel_mps2 DOUBLE,
        length_m DOUBLE,
        vehicle_class INTEGER,
        leader_id BIGINT,
        position_smooth_m DOUBLE,
        speed_smooth_mps DOUBLE,
        accel_smooth_mps2 DOUBLE,
        lateral_m DOUBLE,
        location VARCHAR
    """,
    "events": """
        event_id BIGINT PRIMARY KEY,
        source_id BIGINT NOT NULL,
        follower_id BIGINT,
        leader_id BIGINT,
        lane INTEGER,
        t_start_s DOUBLE NOT NULL,
        duration_s DOUBLE NOT NULL,
        n_samples BIGINT NOT NULL,
        driver_id VARCHAR,
        run_id VARCHAR,
        split VARCHAR,
        period VARCHAR,
        location VARCHAR,
        speed_limit_mps DOUBLE,
        mean_gap_m DOUBLE,
        min_gap_m DOUBLE,
        mean_speed_mps DOUBLE,
        n_negative_gap BIGINT NOT NULL DEFAULT 0,
        max_abs_accel_mps2 DOUBLE,
        flag_negative_gap BOOLEAN NOT NULL DEFAULT false,
        flag_hard_accel BOOLEAN NOT NULL DEFAULT false
    """,
    "event_samples": """
        event_id BIGINT NOT NULL,
        k BIGINT NOT NULL,
        t_s DOUBLE NOT NULL,
        gap_m DOUBLE NOT NULL,
        speed_mps DOUBLE NOT NULL,
        accel_mps2 DOUBLE NOT NULL,
        lead_speed_mps DOUBLE NOT NULL,
        speed_limit_mps DOUBLE NOT NULL,
        PRIMARY KEY (event_id, k)
    """,
    "irl_fits": """
        fit_id VARCHAR PRIMARY KEY,
        acceleration DOUBLE NOT NULL,
        desired_speed DOUBLE NOT NULL,
        relative_speed DOUBLE NOT NULL,
        relative_distance DOUBLE NOT NULL,
        tau_h_s DOUBLE NOT NULL,
        ds_m DOUBLE NOT NULL,
        speed_limit_mps DOUBLE,
        horizon INTEGER NOT NULL,
        data VARCHAR,
        log_likelihood DOUBLE,
        method VARCHAR,
        options JSON,
        validation JSON,
        code_version VARCHAR,
        created_at TIMESTAMPTZ NOT NULL DEFAULT current_timestamp
    """,
    "sweeps": """
        sweep_id VARCHAR PRIMARY KEY,
        created_at TIMESTAMPTZ NOT NULL DEFAULT current_timestamp,
        options JSON,
        av_model VARCHAR,
        hv0_model VARCHAR,
        fit_id VARCHAR,
        max_steps INTEGER,
        engine VARCHAR,
        n_runs INTEGER,
        code_version VARCHAR
    """,
    "runs": """
        run_id VARCHAR PRIMARY KEY,
        scenario VARCHAR NOT NULL,
        svo DOUBLE NOT NULL,
        fit_id VARCHAR,
        config JSON,
        rrd_path VARCHAR,
        sweep_id VARCHAR,
        av_model VARCHAR,
        hv0_model VARCHAR,
        adaptation JSON,
        created_at TIMESTAMPTZ NOT NULL DEFAULT current_timestamp,
        av_controller VARCHAR NOT NULL DEFAULT 'stackelberg',
        metric_settings JSON,
        perturbation_start_s DOUBLE,
        string_amplification DOUBLE,
        string_amplification_peak DOUBLE,
        string_amplification_by_vehicle JSON
    """,
    "run_beliefs": """
        run_id VARCHAR NOT NULL,
        t_s DOUBLE NOT NULL,
        acceleration DOUBLE,
        desired_speed DOUBLE,
        relative_speed DOUBLE,
        relative_distance DOUBLE,
        tau_h_s DOUBLE,
        ds_m DOUBLE
    """,
    "run_metrics": """
        run_id VARCHAR NOT NULL,
        vehicle VARCHAR NOT NULL,
        mean_gap_m DOUBLE,
        mean_time_headway_s DOUBLE,
        min_gap_m DOUBLE,
        n_headway_excluded BIGINT,
        min_ttc_s DOUBLE,
        tet_s DOUBLE,
        tit_s2 DOUBLE,
        max_drac_mps2 DOUBLE,
        rms_accel_mps2 DOUBLE,
        rms_jerk_mps3 DOUBLE,
        fuel_ml DOUBLE,
        fuel_l_per_100km DOUBLE,
        PRIMARY KEY (run_id, vehicle)
    """,
    "run_steps": """
        run_id VARCHAR NOT NULL,
        k BIGINT NOT NULL,
        t_s DOUBLE NOT NULL,
        vehicle VARCHAR NOT NULL,
        gap_m DOUBLE,
        speed_mps DOUBLE,
        accel_mps2 DOUBLE,
        input_mps2 DOUBLE,
        step_ms DOUBLE,
        iterations INTEGER,
        fallback VARCHAR,
        br_error DOUBLE,
        prediction_error DOUBLE,
        position_m DOUBLE
    """,
}
