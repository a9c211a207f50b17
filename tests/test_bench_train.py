"""experiments.bench.bench_train: its table, and its errors for bad arguments."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import pytest

from experiments.bench import bench_train
from tests.helpers import PLANNER_FLAG_ERRORS


def test_prints_a_row_of_positive_numbers_per_model(capsys):
    args = ["--models", "vin", "--batches", "1", "--batch-size", "4", "--eval-mazes", "4",
            "--repeats", "1"]
    assert bench_train.main(args) == 0
    out = capsys.readouterr().out
    assert "| bound train | bound eval |" in out
    rows = re.findall(r"^\| vin K=20 F=5 micro \d+ \|(.*)\|$", out, re.MULTILINE)
    assert len(rows) == 2  # one in the speed table, one in the memory table
    values = [float(v) for v in rows[0].split("|")]
    assert len(values) == 9 and all(v > 0 for v in values)
    # the memory table: temp/argument/output/code/total of the epoch and the evaluation
    assert "| model | " + " | ".join(bench_train.MEMORY_HEAD) + " |" in out
    memory = [float(v) for v in rows[1].split("|")]
    assert len(memory) == 10 and all(v >= 0 for v in memory)
    for train_or_eval in (memory[:5], memory[5:]):
        temp, argument, output, _, total = train_or_eval
        assert argument > 0 and total >= max(temp, argument)


def test_memory_only_compiles_remat_off_and_on(capsys):
    args = ["--memory-only", "--models", "gppn", "--size", "8", "--k", "12", "--f", "3",
            "--l-h", "8", "--batch-size", "2"]
    assert bench_train.main(args) == 0
    out = capsys.readouterr().out
    assert "nothing runs" in out and "cpu" in out
    off = re.findall(r"^\| gppn K=12 F=3 l_h=8 micro 2 \|(.*)\|$", out, re.MULTILINE)
    on = re.findall(r"^\| gppn K=12 F=3 l_h=8 remat -1 \(=3\) micro 2 \|(.*)\|$", out,
                    re.MULTILINE)
    assert len(off) == len(on) == 1
    off, on = ([float(v) for v in row[0].split("|")] for row in (off, on))
    # the training step keeps fewer residuals; arguments (data, parameters) are the same
    assert on[0] < off[0] and on[1] == off[1]


def test_memory_stats_counts_bytes():
    """A [64,64] float32 argument and output are 16 KiB each (a hand count); the analysis
    may be missing on a backend, which gives None and "n/a" cells."""
    compiled = jax.jit(lambda x: jnp.sin(x) @ x).lower(
        jax.ShapeDtypeStruct((64, 64), jnp.float32)).compile()
    stats = bench_train.memory_stats(compiled)
    assert stats["argument"] == stats["output"] == 64 * 64 * 4
    assert stats["total"] == stats["argument"] + stats["output"] + stats["temp"] - stats["alias"]

    class NoAnalysis:
        def __init__(self, error):
            self.error = error

        def memory_analysis(self):
            if self.error:
                raise NotImplementedError
            return None

    assert bench_train.memory_stats(NoAnalysis(False)) is None
    assert bench_train.memory_stats(NoAnalysis(True)) is None
    assert bench_train.memory_cells(None) == ["n/a"] * 5


@pytest.mark.parametrize("args, message", [
    (["--models", "lstm"], "unknown --models ['lstm']"),
    (["--repeats", "0"], "must be >= 1"),
    (["--micro-batch", "-1"], "--micro-batch must be >= 0, got -1"),
    (["--remat", "-2"], "remat must be 0 (off), n >= 1"),
    *PLANNER_FLAG_ERRORS,
    (["--size", "3"], "--size must be >= 5, got 3"),
    (["--impl", "fast"], "unknown impl 'fast'"),
])
def test_bad_arguments_get_one_clear_error(args, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        bench_train.main(args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
