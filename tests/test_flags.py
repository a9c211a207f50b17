"""The comma-separated integer flags: one parser, one error naming the flag and the value."""

from __future__ import annotations

import pytest

from experiments.studies import long_horizon_data
from jgppn.cli.flags import int_list


def test_int_list_reads_entries_in_order_with_spaces():
    assert int_list("--sizes", "15, 28 ,49") == (15, 28, 49)
    assert int_list("--sizes", "7") == (7,)
    assert int_list("--edges", "-3,0", minimum=None) == (-3, 0)


@pytest.mark.parametrize("text, message", [
    ("15,x", "--sizes '15,x': give comma-separated integers such as 15,28"),
    ("", "--sizes '': give comma-separated integers"),
    ("15,,28", "--sizes '15,,28': give comma-separated integers"),
    ("1.5", "--sizes '1.5': give comma-separated integers"),
    ("15,3,4", "--sizes '15,3,4': every entry must be at least 5, got 3, 4")])
def test_int_list_names_the_flag_and_the_bad_value(text, message):
    with pytest.raises(ValueError) as err:
        int_list("--sizes", text, minimum=5)
    assert message in str(err.value)


@pytest.mark.parametrize("sizes, message", [
    ("15,y", "--sizes '15,y': give comma-separated integers"),
    ("15,2", "--sizes '15,2': every entry must be at least 5, got 2")])
def test_long_horizon_data_names_bad_sizes(sizes, message, capsys):
    with pytest.raises(SystemExit) as err:
        long_horizon_data.main(["--sizes", sizes])
    assert err.value.code == 2 and message in capsys.readouterr().err
