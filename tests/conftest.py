"""Shared fixtures of all test tiers: the shared real data folder (skip when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = PROJECT_ROOT.parent / "shared" / "data"
I80_PAIRS = SHARED_DATA / "ngsim" / "i80-pairs"


@pytest.fixture
def i80_pairs() -> Path:
    if not (I80_PAIRS / "manifest.csv").exists():
        pytest.skip(f"real I-80 pairs not found at {I80_PAIRS}")
    return I80_PAIRS
