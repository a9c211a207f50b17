"""experiments.bench_train: its table, and its errors for bad arguments."""

from __future__ import annotations

import re

import pytest

from experiments import bench_train


def test_prints_a_row_of_positive_numbers_per_model(capsys):
    args = ["--models", "vin", "--batches", "1", "--batch-size", "4", "--eval-mazes", "4",
            "--repeats", "1"]
    assert bench_train.main(args) == 0
    out = capsys.readouterr().out
    assert "| bound train | bound eval |" in out
    rows = re.findall(r"^\| vin K=20 F=5 micro \d+ \|(.*)\|$", out, re.MULTILINE)
    assert len(rows) == 1
    values = [float(v) for v in rows[0].split("|")]
    assert len(values) == 9 and all(v > 0 for v in values)


@pytest.mark.parametrize("args, message", [
    (["--models", "lstm"], "unknown --models ['lstm']"),
    (["--repeats", "0"], "must be >= 1"),
    (["--micro-batch", "-1"], "--micro-batch must be >= 0, got -1"),
])
def test_bad_arguments_get_one_clear_error(args, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        bench_train.main(args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
