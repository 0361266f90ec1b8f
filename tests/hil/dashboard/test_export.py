"""The CSV export on its own: the rows of a range, exact numbers, empty fields for missing
values, named states (the hub's tests check it on stored records)."""

from __future__ import annotations

import csv
import io
import math

from hil.dashboard.export import LEADING_COLUMNS, csv_number, export_rows, row_range, to_csv


def test_the_range_is_inclusive_at_both_ends() -> None:
    x = [0.0, 0.5, 1.0, 1.5, 2.0]
    assert row_range(x, None, None) == (0, 5)
    assert row_range(x, 0.5, 1.5) == (1, 4)
    assert row_range(x, 0.6, 1.4) == (2, 3)
    assert row_range(x, 3.0, None) == (5, 5)


def test_numbers_are_exact_and_missing_values_empty() -> None:
    assert csv_number(0.1) == "0.1" and float(csv_number(1 / 3)) == 1 / 3
    assert csv_number(math.nan) == "" and csv_number(math.inf) == ""


def test_rows_and_header() -> None:
    rows = export_rows([0.0, 0.005], [7, 8], [10.0, 10.005], [1.5e9, math.nan], [0, 9],
                       {0: "ACTIVE"}, [[1.0, math.nan], [2.5, 3.5]], 0, 2)
    text = to_csv(("e_w", "p1"), rows)
    got = list(csv.reader(io.StringIO(text)))
    assert got[0] == [*LEADING_COLUMNS, "e_w", "p1"]
    assert got[1] == ["0.0", "7", "10.0", "1500000000.0", "ACTIVE", "1.0", "2.5"]
    assert got[2] == ["0.005", "8", "10.005", "", "?", "", "3.5"]
    assert export_rows([0.0], [1], [0.0], [0.0], [0], {}, [], 1, 1) == []
