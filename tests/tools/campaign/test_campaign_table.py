"""The results table: rows round-trip through the kept case files (non-finite numbers
included, property-tested) and the Parquet table, which pandas and Dask read back alike."""

from __future__ import annotations

import math
from pathlib import Path

from campaign_support import same_rows
from hypothesis import given, settings
from hypothesis import strategies as st

from finhil.tools.campaign import table

values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**62, 2**62),
                   st.text(max_size=20), st.booleans())


@settings(max_examples=60, deadline=None)
@given(row=st.dictionaries(st.text(min_size=1, max_size=12).filter(lambda k: k != "case"),
                           values, max_size=8), case=st.integers(0, 999))
def test_case_files_round_trip(tmp_path_factory, row: dict, case: int) -> None:
    out = tmp_path_factory.mktemp("t")
    row = {**row, "case": case}
    table.save_case(out, row)
    back = table.load_case(out, case)
    assert same_rows(row, back, skip=()) == []
    assert table.finished(out, case + 1) == {case} and table.finished(out, case) == set()


def test_parquet_reads_back_in_pandas_and_dask(tmp_path: Path) -> None:
    import dask.dataframe as dd
    import pandas as pd

    rows = [{"case": 1, "arm": "b", "x": 2.0, "settling_time_s": math.inf, "verdict": "fail",
             "ok.a": False},
            {"case": 0, "arm": "a", "x": math.nan, "y": 3, "settling_time_s": 12.5,
             "verdict": "pass", "ok.a": True}]
    path = table.write_table(tmp_path, rows)
    df = pd.read_parquet(path)
    assert list(df["case"]) == [0, 1]  # by case
    assert list(df.columns) == ["case", "arm", "x", "y", "settling_time_s", "ok.a", "verdict"]
    assert math.isinf(df["settling_time_s"][1]) and math.isnan(df["x"][0])
    assert df["y"].isna()[1]  # a column a row lacks is null there
    ddf = dd.read_parquet(str(path)).compute()
    pd.testing.assert_frame_equal(ddf.reset_index(drop=True), df, check_dtype=False)
