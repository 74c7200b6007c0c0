"""The shared argparse value types: what each accepts, and its one-line refusal."""

from __future__ import annotations

import argparse

import pytest

from misc_mapstore.cli_args import count, nonneg_float, positive_float, positive_int


@pytest.mark.parametrize(("fn", "good", "bad"), [
    (positive_float, {"1.5": 1.5, "1e3": 1000.0, " 2 ": 2.0},
     {"0": "must be a finite number > 0, got '0'", "inf": "must be a finite number > 0, got 'inf'",
      "nan": "must be a finite number > 0, got 'nan'", "x": "not a number: 'x'"}),
    (nonneg_float, {"0": 0.0, "-0": -0.0, "2.5": 2.5},
     {"-1": "must be a finite number >= 0, got '-1'", "-inf": "must be a finite number >= 0, got '-inf'",
      "": "not a number: ''"}),
    (positive_int, {"1": 1, "30": 30},
     {"0": "must be >= 1, got '0'", "1.5": "not an integer: '1.5'"}),
    (count, {"0": 0, "7": 7},
     {"-1": "must be >= 0, got '-1'", "x": "not an integer: 'x'"}),
])
def test_types_accept_and_refuse_in_one_line(fn, good, bad):
    for text, value in good.items():
        got = fn(text)
        assert got == value and type(got) is type(value), text
    for text, message in bad.items():
        with pytest.raises(argparse.ArgumentTypeError) as e:
            fn(text)
        assert str(e.value) == message
