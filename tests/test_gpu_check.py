"""The prepared device check: its dry run covers every code path, its budget is kept, and a
run killed at the budget leaves what it measured."""

import json
import os
import subprocess
import sys

import jax
import pytest

from experiments import gpu_check, paper_cells

# GPPN Moore first (the default's first cell), then a VIN cell at another learning rate; the
# dry run trains two cells at most, so the third stays out
DRY_CELLS = ("gppn-moore-k30-f9", "vin-news-k20-f5-lr0.01", "vin-news-k5-f5")


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("gpu_check")
    code = gpu_check.main(["--dry-run", "--out", str(out / "results"),
                           "--runs-dir", str(out / "runs"), "--cells", ",".join(DRY_CELLS)])
    return code, out / "results" / "cpu-dry-run"


def test_dry_run_measures_every_section(dry_run):
    code, out_dir = dry_run
    assert code == 0
    data = json.loads((out_dir / "check.json").read_text())
    assert data["status"] == "finished" and data["dry_run"] is True
    sections = data["sections"]
    assert sections["environment"][0]["backend"] == jax.default_backend()
    rows = sections["train"]
    expected = gpu_check.train_variants(gpu_check.DRY)
    assert [(r["model"], r["precision"], r["progress"]) for r in rows] == [
        (m, p, progress) for m, p, _, progress in expected]
    assert any(r["progress"] for r in rows)  # the in-epoch callback's path ran too
    for row in rows:  # every row measured: no skip, no error, positive rates
        assert "skipped" not in row and "error" not in row, row
        assert row["train_mazes_s"] > 0 and row["eval_mazes_s"] > 0
        assert row["xla_train_mib"] > 0 and row["xla_eval_mib"] > 0  # CPU gives an analysis
    assert {r["model"] for r in rows} == {"vin", "gppn", "hypervin"}
    assert {r["precision"] for r in rows} == set(gpu_check.PRECISIONS)
    assert {r["impl"] for r in rows} == set(gpu_check.implementations())
    sweep = sections["sweep"]
    assert [r["runs"] for r in sweep] == list(gpu_check.DRY.sweep_runs)
    assert sweep[0]["summed_over_single"] == 1.0
    assert all(r["mazes_s_summed"] > 0 for r in sweep)
    runs = sections["paper_run"]
    assert [r["cell"] for r in runs] == list(DRY_CELLS[:2])
    for run in runs:
        assert run["epochs_done"] == run["epochs"] == gpu_check.DRY.run["epochs"]
        assert 0 <= run["test_opt"] <= 1 and "full_run_s" in run
        epochs = [r for r in sections["paper_run_epochs"] if r["cell"] == run["cell"]]
        assert [r["epoch"] for r in epochs] == list(range(1, run["epochs"] + 1))
        # the cell's files, in the layout of results_cpu/paper-cells/, without checkpoints
        cell_dir = out_dir / "paper-cells" / run["cell"]
        files = sorted(os.listdir(cell_dir))
        assert files == ["config.json", "device.json", "history.jsonl", "summary.json"]
        history = (cell_dir / "history.jsonl").read_text().splitlines()
        assert len(history) == run["epochs"]
        # the cell's own kernel, seed and optimizer; only the sizes shrink in the dry run
        cell = paper_cells.CELLS_BY_NAME[run["cell"]]
        config = json.loads((cell_dir / "config.json").read_text())
        assert (config["mechanism"], config["seed"]) == (cell.mechanism, cell.seed)
        assert config["config"]["planner"]["model"] == cell.model
        assert config["config"]["optimizer"] == "rmsprop"
        assert config["hparams"]["learning_rate"] == pytest.approx(cell.lr)
    assert not (out_dir / "paper-cells" / DRY_CELLS[2]).exists()
    # the staged studies, one planner each (every planner trains in their own tests)
    (symplan,) = sections["symplan"]  # SymGPPN trained to its last epoch
    assert symplan == {"size": 7, "symgppn": "1/1"}
    assert "| SymGPPN | 1 | test |" in (out_dir / "symplan" / "m7.md").read_text()
    (long_horizon,) = sections["long_horizon"]  # the smoke preset's first depth, one epoch
    assert long_horizon == {"size": 9, "dtvin-k4": "1/1"}
    table = (out_dir / "long-horizon" / "m9.md").read_text()
    # finished: no "of", a bucket table row for %Success and one for %Optimal
    assert table.count("| DT-VIN | 4 | 1 | ") == 2
    text = (out_dir / "check.md").read_text()
    assert "## train" in text and "## sweep" in text and "## paper_run" in text


def test_rows_are_skipped_once_the_budget_is_spent(tmp_path):
    rec = gpu_check.Recorder(str(tmp_path), {"device": "x", "dry_run": True, "budget_s": 1.0,
                                             "started": "now", "started_unix": 0.0})
    spent = gpu_check.Budget(0.0)
    gpu_check.check_train(rec, gpu_check.DRY, spent, reserve=0.0)
    gpu_check.check_sweep(rec, gpu_check.DRY, spent, reserve=0.0)
    cells = [paper_cells.CELLS_BY_NAME[name] for name in DRY_CELLS[:2]]
    gpu_check.check_paper_run(rec, gpu_check.DRY, spent, str(tmp_path), str(tmp_path / "r"),
                              cells)
    data = json.loads((tmp_path / "check.json").read_text())
    rows = [r for name in ("train", "sweep", "paper_run") for r in data["sections"][name]]
    assert rows and all(r.get("skipped") == "budget" for r in rows)
    assert len(data["sections"]["train"]) == len(gpu_check.train_variants(gpu_check.DRY))
    assert [r["cell"] for r in data["sections"]["paper_run"]] == list(DRY_CELLS[:2])


def test_the_default_cells_are_the_unfinished_ones(tmp_path):
    done = tmp_path / "gppn-moore-k30-f9"
    done.mkdir()
    (done / "summary.json").write_text("{}")
    running = tmp_path / "vin-news-k20-f5-seed1"  # a history and no summary: not finished
    running.mkdir()
    (running / "history.jsonl").write_text("")
    names = [c.name for c in gpu_check.unfinished_cells(str(tmp_path))]
    expected = [c.name for c in paper_cells.CELLS
                if c.name != "gppn-moore-k30-f9" and c.data == "jgppn"]
    assert names == expected
    assert names[0] == "gppn-news-k20-f11" and "vin-news-k20-f5-seed1" in names
    assert "vin-news-k20-f5-authorsdata" not in names  # their generator is not on the device


def test_hard_stop_keeps_what_was_measured(tmp_path):
    """A step that overruns: the timer marks the results and ends the process (exit 3)."""
    script = (
        "import time\n"
        "from experiments import gpu_check\n"
        f"rec = gpu_check.Recorder({str(tmp_path)!r}, {{'device': 'x', 'dry_run': True,\n"
        "    'budget_s': 0.5, 'started': 'now', 'started_unix': time.time()})\n"
        "rec.add('train', {'model': 'vin', 'train_mazes_s': 1.0})\n"
        "gpu_check.start_hard_stop(rec, 0.5, str(rec.out_dir))\n"
        "time.sleep(30)\n")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONPATH": root, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", script], cwd=root, env=env, timeout=60,
                          capture_output=True, text=True)
    assert proc.returncode == 3, proc.stderr
    data = json.loads((tmp_path / "check.json").read_text())
    assert data["status"] == "stopped at the budget"
    assert data["sections"]["train"] == [{"model": "vin", "train_mazes_s": 1.0}]


def test_device_name_is_a_file_name(monkeypatch):
    class Device:
        device_kind = "NVIDIA H100 80GB HBM3"

    monkeypatch.setattr(jax, "devices", lambda: [Device()])
    assert gpu_check.device_name() == "nvidia-h100-80gb-hbm3"


@pytest.mark.parametrize("argv, message", [
    (["--dry-run", "--budget-s", "0"], "--budget-s must be positive"),
    (["--dry-run", "--skip", "bogus"], "unknown sections"),
    (["--dry-run", "--cells", "gppn-moore-k30-f9,gppn-news-k99-f1"],
     "unknown cells ['gppn-news-k99-f1']"),
    (["--dry-run", "--cells", ","], "unknown cells [',']"),
    (["--dry-run", "--cells", "vin-news-k20-f5-authorsdata"], "authors' generator"),
])
def test_bad_arguments_name_the_value(argv, message, capsys):
    with pytest.raises(SystemExit) as err:
        gpu_check.main(argv)
    assert err.value.code == 2
    assert message in capsys.readouterr().err


def test_each_cell_runs_at_its_own_sizes_on_the_device(tmp_path, monkeypatch):
    """The device run trains a cell at the cell's own dataset sizes, maze side, planner and
    epochs; the dry run at its small overrides."""
    for name, counts, maze in (("gppn-news-k20-f11", (25000, 5000, 5000), 15),
                               ("vin-news-k20-f5-n10k", (10000, 2000, 2000), 15),
                               ("gppn-news-k20-f11-n100k", (100000, 10000, 10000), 15),
                               ("gppn-news-k56-f11-m28", (25000, 5000, 5000), 28)):
        cell = paper_cells.CELLS_BY_NAME[name]
        assert gpu_check.cell_settings(gpu_check.PAPER, cell) == (cell.train_config(), counts,
                                                                  maze)
    for name in ("vin-news-k20-f5-n10k", "gppn-news-k56-f11-m28"):
        config, counts, maze = gpu_check.cell_settings(gpu_check.DRY,
                                                       paper_cells.CELLS_BY_NAME[name])
        assert (counts, maze) == ((16, 8, 8), 7)
        assert (config.planner.k, config.planner.l_h, config.epochs) == (3, 4, 2)

    class Built(Exception):
        pass

    def build_dataset(seed, mechanism, size, *counts, progress):  # stop before training
        raise Built(seed, mechanism, size, counts)

    monkeypatch.setattr(gpu_check, "build_dataset", build_dataset)
    rec = gpu_check.Recorder(str(tmp_path), {"device": "x", "dry_run": False, "budget_s": 1.0,
                                             "started": "now", "started_unix": 0.0})
    with pytest.raises(Built) as built:
        gpu_check._train_cell(rec, gpu_check.PAPER, gpu_check.Budget(60.0), str(tmp_path),
                              str(tmp_path / "runs"),
                              paper_cells.CELLS_BY_NAME["vin-moore-k28-f5-m28"])
    assert built.value.args == (0, "moore", 28, (25000, 5000, 5000))


def test_the_28x28_sweep_is_queued_last(tmp_path):
    """With every 15x15 cell finished, the default cells are the 28x28 ones, NEWS at K = 56
    first, then the rest of the K in {14, 28, 56} sweep at 100 epochs."""
    for cell in paper_cells.CELLS:
        if cell.size == 15:
            (tmp_path / cell.name).mkdir()
            (tmp_path / cell.name / "summary.json").write_text(
                json.dumps({"epochs_done": cell.epochs, "diverged": False}))
    # a 28x28 cell a budget stopped after 3 epochs stays queued; one done is not
    for name, done in (("vin-news-k14-f5-m28", 3), ("gppn-news-k14-f11-m28", 100)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(
            json.dumps({"epochs_done": done, "diverged": False}))
    cells = gpu_check.unfinished_cells(str(tmp_path))
    assert [c.name for c in cells[:2]] == ["vin-news-k56-f5-m28", "gppn-news-k56-f11-m28"]
    assert {(c.model, c.mechanism, c.k) for c in cells} == {
        (m, mech, k) for m in ("vin", "gppn") for mech in ("news", "moore", "diffdrive")
        for k in (14, 28, 56)} - {("gppn", "news", 14)}
    assert all(c.size == 28 and c.epochs == 100 for c in cells)
