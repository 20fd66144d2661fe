"""Everything that touches the outside world: CLI, DuckDB store, adapters, scenarios, Rerun."""
