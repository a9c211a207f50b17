"""experiments.bench.bench_reduce: its table, and its error for bad arguments (no timing asserted:
benchmarks are commands that print numbers)."""

from __future__ import annotations

import re

import pytest

from experiments.bench import bench_reduce


def test_prints_three_positive_timings_per_shape(capsys):
    assert bench_reduce.main(["--calls", "1", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    rows = re.findall(r"^\| (\[[0-9, ]+\]) \| [^|]+ \|(.*)\|$", out, re.MULTILINE)
    assert [shape for shape, _ in rows] == [str(list(s)) for s, _ in bench_reduce.SHAPES]
    for _, timings in rows:
        values = [float(v) for v in timings.split("|")]
        assert len(values) == 3 and all(v > 0 for v in values)


@pytest.mark.parametrize("flag", ["--calls", "--repeats"])
def test_rejects_a_count_below_one(flag, capsys):
    with pytest.raises(SystemExit):
        bench_reduce.main([flag, "0"])
    assert "--calls and --repeats must be >= 1" in capsys.readouterr().err
