"""The NGSIM raw parser unit: layouts, errors that name the file, de-duplication, feet -> SI.

Hand-checked: 1 ft = 0.3048 m exactly (NIST SP 811, appendix B), so 100 ft = 30.48 m.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from socialav.pipeline.adapters.base import FEET_TO_M
from socialav.pipeline.adapters.ngsim_parse import (
    COLUMNS_18,
    RawTrajectories,
    first_row_per_key,
    parse,
    sniff,
    to_si,
)
from socialav.pipeline.errors import InputError


def txt_row(vid: int, frame: int, local_y_ft: float = 0.0, *, lane: int = 1, cls: int = 2,
            preceding: int = 0, length_ft: float = 15.0, vel_fps: float = 50.0,
            acc_fps2: float = 1.0, local_x_ft: float = 6.0) -> str:
    """One line of the original 18-column whitespace layout (feet, ft/s)."""
    values = {
        "Vehicle_ID": vid, "Frame_ID": frame, "Total_Frames": 100, "Global_Time": 0,
        "Local_X": local_x_ft, "Local_Y": local_y_ft, "Global_X": 0.0, "Global_Y": 0.0,
        "v_Length": length_ft, "v_Width": 6.0, "v_Class": cls, "v_Vel": vel_fps,
        "v_Acc": acc_fps2, "Lane_ID": lane, "Preceding": preceding, "Following": 0,
        "Space_Headway": 0.0, "Time_Headway": 9999.99,
    }
    return "   ".join(str(values[c]) for c in COLUMNS_18)


def write(tmp_path: Path, name: str, lines: list[str]) -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def read(path: Path) -> RawTrajectories:
    frame, layout = parse(path)
    return to_si(frame, layout, path)


PEACHTREE = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "ngsim" / \
    "peachtree-raw" / "NGSIM.csv"


@pytest.mark.skipif(not PEACHTREE.is_file(), reason=f"shared NGSIM data absent ({PEACHTREE})")
def test_a_real_ngsim_row_converted_by_hand(tmp_path: Path) -> None:
    """Line 5 of the real Peachtree export (vehicle 352, frame 3377) against a conversion done
    by hand at 1 ft = 0.3048 m (exact by definition): Local_Y 11.177 ft = 3.3528 + 0.0539496 m,
    Local_X -4.178999999999999 ft (as written, -4.179 to 1e-15) = -(1.2192 + 0.0545592) m,
    v_Vel 33.96 ft/s = 10.0584 + 0.292608 m/s, v_Acc 10.82 ft/s^2 = 3.048 + 0.249936 m/s^2,
    v_length 15 ft = 4.572 m."""
    lines = PEACHTREE.read_text().splitlines()
    assert lines[4].startswith("352,3377,1156,1163368000,-4.178999999999999,11.177,")
    raw = read(write(tmp_path, "NGSIM.csv", [lines[0], lines[4]]))
    checks = [
        (raw.position_m[0], 3.4067496),
        (raw.lateral_m[0], -1.2737592),
        (raw.speed_mps[0], 10.351008),
        (raw.accel_mps2[0], 3.297936),
        (raw.length_m[0], 4.572),
    ]
    for got, by_hand in checks:
        assert got == pytest.approx(by_hand, abs=1e-9)
    assert len(checks) == 5
    assert (raw.vehicle_id[0], raw.frame[0], raw.lane[0], raw.vehicle_class[0]) == \
        (352, 3377, 1, 2)
    assert FEET_TO_M == 0.3048  # DESIGN.md: the international foot


def test_sniff_tells_the_two_layouts_apart() -> None:
    assert sniff(txt_row(1, 1)) == "ngsim-raw (original 18-column whitespace .txt)"
    assert sniff("Vehicle_ID,Frame_ID,Local_Y") == (
        "ngsim-raw (data.transportation.gov CSV with header)"
    )
    assert sniff("driver_id,run_id,t_s") is None
    assert sniff(" ".join(["x"] * 18)) is None


def test_parse_rejects_a_wrong_field_count_naming_the_file(tmp_path: Path) -> None:
    short = " ".join(txt_row(1, 1).split()[:17])
    path = write(tmp_path, "seventeen.txt", [short])
    with pytest.raises(InputError, match="line 1: 17 fields.* has 18") as info:
        parse(path)
    assert info.value.path == path
    assert "seventeen.txt" in str(info.value)


def test_parse_rejects_a_non_numeric_value_naming_line_and_column(tmp_path: Path) -> None:
    bad = txt_row(1, 2).split()
    bad[COLUMNS_18.index("Local_Y")] = "abc"
    path = write(tmp_path, "bad.txt", [txt_row(1, 1), " ".join(bad)])
    with pytest.raises(InputError, match="line 2: non-numeric value 'abc' in column Local_Y"):
        parse(path)


def test_csv_header_names_are_canonical_whatever_their_case(tmp_path: Path) -> None:
    header = ",".join(c.lower() for c in COLUMNS_18) + ",Location"
    row = ",".join(txt_row(7, 3).split()) + ",peachtree"
    frame, layout = parse(write(tmp_path, "export.csv", [header, row]))
    assert "CSV" in layout
    assert {"Vehicle_ID", "v_Length", "Local_Y", "Location"} <= set(frame.columns)


def test_dedup_keeps_the_first_row_in_file_order(tmp_path: Path) -> None:
    lines = [
        txt_row(2, 11, 200.0),
        txt_row(1, 10, 100.0),   # first of key (1, 10): kept
        txt_row(2, 10, 190.0),
        txt_row(1, 10, 999.0),   # repeats (1, 10)
        txt_row(1, 11, 105.0),
        txt_row(1, 10, 555.0),   # repeats (1, 10) again
    ]
    raw = read(write(tmp_path, "dups.txt", lines))
    assert raw.n_rows_read == 6
    assert raw.n_duplicates == 2
    assert list(zip(raw.vehicle_id.tolist(), raw.frame.tolist(), strict=True)) == [
        (1, 10), (1, 11), (2, 10), (2, 11)
    ]
    np.testing.assert_allclose(raw.position_m, np.array([100.0, 105.0, 190.0, 200.0]) * 0.3048,
                               rtol=0, atol=1e-12)


def test_first_row_per_key_is_a_stable_sort() -> None:
    g = np.array([0, 0, 1, 0, 0])
    vid = np.array([5, 5, 5, 3, 5])
    frm = np.array([2, 1, 1, 9, 1])
    keep, n_dup = first_row_per_key(g, vid, frm)
    assert keep.tolist() == [3, 1, 0, 2]  # (0,3,9) (0,5,1: row 1, not 4) (0,5,2) (1,5,1)
    assert n_dup == 1


def test_same_vehicle_and_frame_in_two_locations_is_not_a_duplicate(tmp_path: Path) -> None:
    header = ",".join(COLUMNS_18) + ",Location"
    rows = [",".join(txt_row(1, 10).split()) + f",{place}" for place in ("b", "a", "b")]
    raw = read(write(tmp_path, "two.csv", [header, *rows]))
    assert raw.n_duplicates == 1
    assert raw.location_names == ("b", "a")
    assert raw.location_code.tolist() == [0, 1]
    assert raw.period is None


def test_to_si_converts_feet_and_keeps_ids(tmp_path: Path) -> None:
    line = txt_row(4, 12, 100.0, lane=3, cls=3, preceding=9, length_ft=15.0, vel_fps=50.0,
                   acc_fps2=-10.0, local_x_ft=12.0)
    raw = read(write(tmp_path, "trajectories-0400-0415.txt", [line]))
    assert raw.position_m[0] == pytest.approx(30.48, abs=1e-12)
    assert raw.length_m[0] == pytest.approx(4.572, abs=1e-12)
    assert raw.speed_mps[0] == pytest.approx(15.24, abs=1e-12)
    assert raw.accel_mps2[0] == pytest.approx(-3.048, abs=1e-12)
    assert raw.lateral_m[0] == pytest.approx(3.6576, abs=1e-12)
    assert (raw.vehicle_id[0], raw.frame[0], raw.lane[0], raw.vehicle_class[0],
            raw.preceding[0]) == (4, 12, 3, 3, 9)
    assert raw.period == "trajectories-0400-0415"
    assert len(raw.location_names) == 1 and pd.isna(raw.location_names[0])


def test_negative_ids_are_an_input_error(tmp_path: Path) -> None:
    path = write(tmp_path, "neg.txt", [txt_row(1, 1), txt_row(-1, 2)])
    with pytest.raises(InputError, match="line 2: negative Vehicle_ID"):
        read(path)


def _record(**overrides: Any) -> RawTrajectories:
    """Three valid rows (vehicle 1 at frames 1, 2; vehicle 2 at frame 1), fields overridden."""
    ints = np.array([1, 1, 2])
    fields: dict[str, Any] = {
        "layout": "test", "period": None, "location_code": np.zeros(3, dtype=np.intp),
        "location_names": ("here",), "vehicle_id": ints, "frame": np.array([1, 2, 1]),
        "lane": ints, "vehicle_class": ints, "preceding": ints, "position_m": np.zeros(3),
        "lateral_m": np.zeros(3), "length_m": np.zeros(3), "speed_mps": np.zeros(3),
        "accel_mps2": np.zeros(3), "n_rows_read": 3, "n_duplicates": 0,
    }
    return RawTrajectories(**{**fields, **overrides})


def test_raw_trajectories_validates_shape_order_and_counts() -> None:
    assert _record().n_vehicles == 2
    with pytest.raises(ValueError, match="lane must be 1-D with 3 rows"):
        _record(lane=np.array([1, 2]))
    with pytest.raises(ValueError, match="row 2 is not after row 1"):
        _record(frame=np.array([1, 2, 1]), vehicle_id=np.array([1, 2, 1]))
    with pytest.raises(ValueError, match="row 1 is not after row 0"):
        _record(frame=np.array([1, 1, 1]))
    with pytest.raises(ValueError, match="n_rows_read"):
        _record(n_rows_read=5)
    with pytest.raises(ValueError, match="index location_names"):
        _record(location_code=np.array([0, 0, 1]))
