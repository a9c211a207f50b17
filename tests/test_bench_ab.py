"""experiments.bench_ab: the same-process A/B of two GPPN implementations."""

from __future__ import annotations

import os
import re

import pytest

from experiments import bench_ab

TINY = ["--k", "2", "--l-h", "4", "--size", "5", "--batch", "2", "--micro", "1",
        "--rounds", "1"]
HERE = os.path.join(bench_ab.REPO, bench_ab.GPPN_FILE)


def test_same_file_gives_identical_outputs_and_a_table(capsys):
    assert bench_ab.main(["--a", HERE, *TINY]) == 0
    out = capsys.readouterr().out
    rows = {m.group(1): m.groups()[1:] for m in re.finditer(
        r"^\| (forward|gradient) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|$",
        out, re.MULTILINE)}
    assert set(rows) == {"forward", "gradient"}
    assert all(float(v) > 0 for row in rows.values() for v in row)
    assert "max |logits A - B| = 0;" in out
    assert "max relative gradient difference = 0" in out


def test_bad_versions_and_settings_get_one_clear_error(tmp_path, capsys):
    no_model = tmp_path / "empty.py"
    no_model.write_text("X = 1\n")
    broken = tmp_path / "broken.py"
    broken.write_text("from jgppn.models.common import no_such_helper\n")
    cases = [
        (["--a", str(tmp_path / "missing.py")], "no file"),
        (["--a", str(no_model)], "defines no GPPN class"),
        (["--a", str(broken)], "importing"),
        (["--rev", "no-such-revision-xyz"], "git show no-such-revision-xyz"),
        (["--a", HERE, "--micro", "3"], "--micro 3 must divide --batch 32"),
        (["--a", HERE, "--f", "4"], "--f must be odd"),
        (["--a", HERE, "--rounds", "0"], "--rounds must be >= 1"),
    ]
    for argv, needle in cases:
        with pytest.raises(SystemExit) as exit_info:
            bench_ab.main(argv)
        assert exit_info.value.code == 2
        assert needle in capsys.readouterr().err, argv
