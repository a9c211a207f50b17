"""experiments.bench.bench_ab: the same-process A/B of two GPPN implementations."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import pytest

from experiments.bench import bench_ab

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


# The last commit with the whole GPPN (its fast recurrence included) in jgppn/models/gppn.py.
OLD_LAYOUT_REV = "64af923"


def differences(out: str) -> tuple[float, float]:
    """(max |logits A - B|, max relative gradient difference) from bench_ab's last line."""
    found = re.search(r"max \|logits A - B\| = (\S+); max relative gradient difference = (\S+)",
                      out)
    return float(found.group(1)), float(found.group(2))


def test_a_revision_from_before_the_fused_module_loads_and_agrees(capsys):
    has_rev = subprocess.run(["git", "cat-file", "-e", f"{OLD_LAYOUT_REV}:{bench_ab.GPPN_FILE}"],
                             cwd=bench_ab.REPO, capture_output=True)
    if has_rev.returncode != 0:
        pytest.skip(f"this checkout's history lacks {OLD_LAYOUT_REV}")
    no_fused = subprocess.run(["git", "cat-file", "-e", f"{OLD_LAYOUT_REV}:{bench_ab.FUSED_FILE}"],
                              cwd=bench_ab.REPO, capture_output=True)
    assert no_fused.returncode != 0  # the old layout: gppn.py alone
    assert bench_ab.main(["--rev", OLD_LAYOUT_REV, *TINY]) == 0
    out = capsys.readouterr().out
    assert f"A: {bench_ab.GPPN_FILE} at {OLD_LAYOUT_REV}\n" in out
    assert "B: jgppn/models/gppn.py + gppn_fused.py" in out
    logits, grads = differences(out)
    assert logits < 1e-5 and grads < 1e-5


def test_a_version_runs_its_own_fused_recurrence(tmp_path, capsys):
    # A copy of this checkout's two files, the copy's recurrence changed: A must run the copy's
    # (its logits differ from B's), and this checkout's module must be left in place.
    models = os.path.dirname(HERE)
    shutil.copy(HERE, tmp_path / "gppn.py")
    fused = open(os.path.join(models, "gppn_fused.py")).read()
    shift = "_GATE_SHIFT = np.array([0.5, 0.5, 0.0, 0.5], np.float32)"
    assert fused.count(shift) == 1
    (tmp_path / "gppn_fused.py").write_text(
        fused.replace(shift, "_GATE_SHIFT = np.array([0.5, 0.5, 0.25, 0.5], np.float32)"))
    checkout_fused = sys.modules[bench_ab.FUSED_MODULE]

    assert bench_ab.main(["--a", str(tmp_path / "gppn.py"), *TINY]) == 0
    out = capsys.readouterr().out
    assert "+ gppn_fused.py\nB:" in out
    assert differences(out)[0] > 0
    assert sys.modules[bench_ab.FUSED_MODULE] is checkout_fused
    module = bench_ab.load_gppn_module(str(tmp_path / "gppn.py"), "gppn_copy")
    copy_fused = sys.modules["gppn_copy_fused"]
    assert copy_fused._GATE_SHIFT[2, 0] == 0.25
    assert module.single_gate_recurrence is copy_fused.single_gate_recurrence
    assert sys.modules[bench_ab.FUSED_MODULE] is checkout_fused


def test_a_revision_brings_its_fused_module_where_it_has_one(tmp_path):
    path = bench_ab.file_at_revision("HEAD", str(tmp_path))
    assert os.path.basename(path) == "gppn.py"
    has_fused = subprocess.run(["git", "cat-file", "-e", f"HEAD:{bench_ab.FUSED_FILE}"],
                               cwd=bench_ab.REPO, capture_output=True).returncode == 0
    assert (bench_ab.fused_companion(path) is not None) == has_fused
