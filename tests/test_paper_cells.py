"""Paper-scale cells: their settings are the paper's, their files are published as they
land, and the report shows them beside the paper's numbers."""

import dataclasses
import json
import os

import jax
import numpy as np
import pytest

from experiments import paper_cells as pc
from experiments import report
from jgppn.analysis import reproduce as rp
from jgppn.train.training import HParams
from jgppn.worlds.data import build_dataset


def test_cells_run_at_the_papers_settings():
    tables = rp.load_paper_tables()
    for cell in pc.CELLS:
        config = cell.train_config()
        assert (config.batch_size, config.optimizer) == (32, "rmsprop")
        assert (pc.SIZE, pc.TRAIN, pc.VALID, pc.TEST) == (15, 25000, 5000, 5000)
        hp = cell.hparams()
        assert hp._replace(learning_rate=1e-3) == HParams()  # decay 0.99, eps 1e-6, clip 40
        if cell.model == "hypervin" or "Table 10" in cell.why:  # Table 10's halved sizes
            table10 = tables["table:hypervin"]["settings"]
            assert (config.planner.l_h, config.planner.l_q) == (75, 300)
            assert config.planner.k == table10["K"] == 20
            assert config.planner.f == table10["F"][rp.MODEL_NAMES[cell.model]]
            assert (cell.epochs, cell.lr, cell.mechanism) == (30, 1e-3, "news")
        else:
            assert (config.planner.l_h, config.planner.l_q) == (150, 600)
    first = {(c.model, c.mechanism): (c.k, c.f) for c in pc.CELLS
             if c.lr == 1e-3 and c.size == 15}
    for mech in ("news", "moore", "diffdrive"):  # Table 6's GPPN cells at the best (K, F)
        assert first["gppn", mech] == rp.paper_best_kf(tables, "gppn", mech)
    assert pc.CELLS[0].name == "gppn-news-k20-f11"
    assert {c.name for c in pc.CELLS} >= {"vin-news-k20-f5-lr0.005", "vin-news-k20-f5-lr0.01",
                                          "vin-news-k20-f5-seed1", "vin-news-k5-f5",
                                          "vin-news-k20-f5-authorsdata",
                                          "gppn-news-k20-f11-seed2",
                                          "gppn-news-k20-f11-lr0.01"}
    # Table 10 at the same widths for all three models, and Hyper-VIN over 3 seeds
    assert {"vin-news-k20-f3-lh75-lq300", "gppn-news-k20-f11-lh75-lq300",
            "hypervin-news-k20-f3-seed1-lh75-lq300",
            "hypervin-news-k20-f3-seed2-lh75-lq300"} <= {c.name for c in pc.CELLS}
    table4 = tables["table:2d-varying-train-size"]["settings"]["train_val_test"]
    for cell in pc.CELLS:  # every dataset is one of Table 4's, with its splits
        assert "/".join(f"{n // 1000}k" for n in cell.sizes) == table4[f"{cell.train // 1000}k"]
        side = f"{cell.size}x{cell.size}"
        assert pc.dataset_file(cell).startswith(f"{cell.mechanism}_{side}_{cell.train}_") or (
            cell.data == "authors")
    sizes = {c.name: c.sizes for c in pc.CELLS if c.train != pc.TRAIN}
    assert sizes == {"vin-news-k20-f5-n10k": (10000, 2000, 2000),
                     "gppn-news-k20-f11-n10k": (10000, 2000, 2000),
                     "vin-news-k20-f5-n100k": (100000, 10000, 10000),
                     "gppn-news-k20-f11-n100k": (100000, 10000, 10000)}
    longer = pc.CELLS_BY_NAME["gppn-diffdrive-k30-f9-e30"]  # Table 6's cell, given 30 epochs
    assert dataclasses.replace(longer, epochs=8, tag="", why="") == dataclasses.replace(
        pc.CELLS_BY_NAME["gppn-diffdrive-k30-f9"], why="")
    assert longer.epochs == 30 and longer.train_config().epochs == 30
    for cell in pc.CELLS:  # GPPN's seed and learning-rate cells match its Table 6 cell
        if cell.model == "gppn" and (cell.seed or cell.lr != 1e-3):
            assert (cell.mechanism, cell.k, cell.f, cell.epochs) == ("news", 20, 11, 8)


# every cell's name before maze sizes other than 15 existed: run directories and
# results_cpu/paper-cells/ are named by them
NAMES_BEFORE_SIZES = (
    "gppn-news-k20-f11", "vin-news-k20-f5", "gppn-moore-k30-f9", "gppn-diffdrive-k30-f9",
    "vin-news-k20-f5-seed1", "vin-news-k20-f5-seed2", "vin-news-k20-f5-authorsdata",
    "vin-news-k20-f5-lr0.005", "vin-news-k20-f5-lr0.01", "vin-news-k5-f5", "vin-news-k10-f5",
    "hypervin-news-k20-f3-lh75-lq300", "vin-moore-k30-f5", "vin-diffdrive-k30-f3",
    "gppn-diffdrive-k30-f9-e30", "gppn-news-k20-f11-seed1", "gppn-news-k20-f11-seed2",
    "gppn-news-k20-f11-lr0.005", "gppn-news-k20-f11-lr0.01", "vin-news-k20-f3-lh75-lq300",
    "gppn-news-k20-f11-lh75-lq300", "hypervin-news-k20-f3-seed1-lh75-lq300",
    "hypervin-news-k20-f3-seed2-lh75-lq300", "vin-news-k20-f5-n10k", "gppn-news-k20-f11-n10k",
    "vin-news-k20-f5-n100k", "gppn-news-k20-f11-n100k", "vin-news-k10-f9")


def test_the_earlier_cells_keep_their_names_and_dataset_files():
    names = [c.name for c in pc.CELLS]
    assert [n for n in names if n in NAMES_BEFORE_SIZES] == list(NAMES_BEFORE_SIZES)
    assert all(pc.CELLS_BY_NAME[n].size == 15 for n in NAMES_BEFORE_SIZES)
    assert pc.dataset_file(pc.CELLS_BY_NAME["gppn-news-k20-f11"]) == \
        "news_15x15_25000_5000_5000_seed0.npz"
    assert pc.dataset_file(pc.CELLS_BY_NAME["vin-news-k20-f5-n10k"]) == \
        "news_15x15_10000_2000_2000_seed0.npz"
    assert pc.dataset_file(pc.CELLS_BY_NAME["vin-news-k20-f5-authorsdata"]) == \
        "authors_news_15x15_25000_5000_5000_seed0.npz"
    # every cell that results_cpu/paper-cells/ holds is one of CELLS, under the same name
    published = [n for n in os.listdir(os.path.join(os.path.dirname(__file__), "..",
                                                    "results_cpu", "paper-cells"))
                 if not n.startswith(".")]
    assert published and set(published) <= set(pc.CELLS_BY_NAME)


def test_gppn_for_30_epochs_on_every_kernel():
    """GPPN's Table 6 cells again for the paper's 30 epochs (fresh runs: tag e30)."""
    for name in ("gppn-news-k20-f11", "gppn-moore-k30-f9", "gppn-diffdrive-k30-f9"):
        short, longer = pc.CELLS_BY_NAME[name], pc.CELLS_BY_NAME[name + "-e30"]
        assert (short.epochs, longer.epochs, longer.train_config().epochs) == (8, 30, 30)
        assert dataclasses.replace(longer, epochs=8, tag="", why="") == dataclasses.replace(
            short, why="")
        assert pc.dataset_file(longer) == pc.dataset_file(short)


def test_the_28x28_cells_follow_the_maze_size_table():
    tables = rp.load_paper_tables()
    settings = tables["table:2d-varying-maze-size"]["settings"]
    big = [c for c in pc.CELLS if c.size != 15]
    assert {c.size for c in big} == {28}
    # its sweep: both models, every kernel, each K of the table's sweep once, at the model's
    # best F at 15x15 (Table 2's bold cell), 25k/5k/5k, lr 1e-3, the table's 100 epochs
    assert sorted((c.model, c.mechanism, c.k) for c in big) == sorted(
        (m, mech, k) for m in ("vin", "gppn") for mech in ("news", "moore", "diffdrive")
        for k in settings["K_sweep"]["28"])
    for cell in big:
        assert cell.f == rp.paper_best_kf(tables, cell.model, cell.mechanism)[1]
        assert (cell.epochs, cell.sizes, cell.lr, cell.seed, cell.data) == (
            settings["epochs"]["28"], (25000, 5000, 5000), 1e-3, 0, "jgppn")
        assert (cell.l_h, cell.l_q, cell.tag) == (150, 600, "")
        assert cell.name == f"{cell.model}-{cell.mechanism}-k{cell.k}-f{cell.f}-m28"
        assert pc.dataset_file(cell) == f"{cell.mechanism}_28x28_25000_5000_5000_seed0.npz"
    names = [c.name for c in pc.CELLS]
    # NEWS at K = 56 (the appendix figure's K at m = 28) before the 15x15 cells the issue
    # does not name; the rest of the sweep last, NEWS first
    assert names.index("vin-news-k56-f5-m28") < names.index("vin-news-k20-f5-n100k")
    assert names.index("gppn-news-k56-f11-m28") < names.index("vin-news-k20-f5-n100k")
    rest = [c for c in big if c.k != 56 or c.mechanism != "news"]
    assert list(pc.CELLS[-len(rest):]) == rest
    assert [c.mechanism for c in rest][:4] == ["news"] * 4
    assert pc.Cell("vin", "news", 20, 5, 30, "", train=10000, size=28).name == \
        "vin-news-k20-f5-n10k-m28"


@pytest.mark.parametrize("size", [4, 15.0, True, "28"])
def test_a_bad_maze_size_is_named(size):
    with pytest.raises(ValueError, match=f"size={size!r}: a maze side is an integer >= 5"):
        pc.Cell("vin", "news", 20, 5, 30, "", size=size)


def test_a_28x28_cell_builds_and_reloads_its_own_size(tmp_path, monkeypatch):
    """dataset_for builds a cell's dataset at the cell's side and reloads the file at it."""
    calls = []

    def fake_build(seed, mechanism, size, *counts, progress):
        calls.append((seed, mechanism, size, counts))
        return build_dataset(seed, mechanism, size, 8, 4, 4, progress=False)

    monkeypatch.setattr(pc, "build_dataset", fake_build)
    cell = pc.CELLS_BY_NAME["vin-news-k56-f5-m28"]
    dataset, path = pc.dataset_for(cell, str(tmp_path), progress=False)
    assert calls == [(0, "news", 28, (25000, 5000, 5000))]
    assert path == str(tmp_path / "news_28x28_25000_5000_5000_seed0.npz")
    assert dataset.size == 28 and dataset.train.mazes.shape[-2:] == (28, 28)
    again, _ = pc.dataset_for(cell, str(tmp_path), progress=False)
    assert len(calls) == 1 and again.size == 28
    np.testing.assert_array_equal(again.train.mazes, dataset.train.mazes)


def test_unknown_cell_is_named(capsys):
    assert pc.main(["--cells", "gppn-news-k99-f1"]) == 2
    assert "unknown cells ['gppn-news-k99-f1']" in capsys.readouterr().err


def _fake_cell(root, name, planner, epochs, curve, summary=None, lr=1e-3, seed=0,
               data="/somewhere/news_15x15_25000_5000_5000_seed0.npz", config_extra=None,
               cpu_seconds=None, size=15):
    run = root / "run" / name
    run.mkdir(parents=True)
    config = {"planner": planner, "epochs": epochs, **(config_extra or {})}
    record = {"config": config, "hparams": {
        "learning_rate": lr}, "mechanism": planner["mechanism"], "size": size, "seed": seed,
        "data": data}
    (run / "config.json").write_text(json.dumps(record))
    timing = {"wall_seconds": 1800.0} if cpu_seconds is None else {
        "wall_seconds": 1800.0, "cpu_seconds": cpu_seconds}
    (run / "history.jsonl").write_text("".join(
        json.dumps({"epoch": i + 1, "val_opt": v, **timing}) + "\n"
        for i, v in enumerate(curve)))
    if summary:
        (run / "summary.json").write_text(json.dumps(summary))
    pc.publish(str(run), str(root / "results" / name))
    return root / "results" / name


def test_publish_and_the_report_section(tmp_path):
    gppn = {"model": "gppn", "mechanism": "news", "k": 20, "f": 11}
    done = _fake_cell(tmp_path, "gppn-news-k20-f11", gppn, 2, [0.8, 0.93],
                      {"test_opt": 0.95, "test_suc": 0.96}, cpu_seconds=3420.0)
    assert sorted(p.name for p in done.iterdir()) == ["config.json", "device.json",
                                                      "history.jsonl", "summary.json"]
    assert json.loads((done / "device.json").read_text()) == {
        "backend": jax.default_backend(), "device_kind": jax.devices()[0].device_kind,
        "devices": jax.device_count(), "jax": jax.__version__,
        "host_cpu": pc.device_record()["host_cpu"]}
    # a cell run on an accelerator (experiments.gpu_check) says so in the device column
    (done / "device.json").write_text(json.dumps({"device_kind": "NVIDIA H100 80GB HBM3"}))
    vin = {"model": "vin", "mechanism": "news", "k": 20, "f": 5}
    running = _fake_cell(tmp_path, "vin-news-k20-f5", vin, 30, [0.4])
    assert not (running / "summary.json").exists()
    (running / "device.json").unlink()  # cells published before device.json ran on the CPU
    _fake_cell(tmp_path, "vin-news-k20-f5-lr0.01", vin, 30, [0.1, 0.3],
               {"test_opt": 0.31, "test_suc": 0.33}, lr=1e-2)
    assert pc.is_finished(pc.CELLS_BY_NAME["gppn-news-k20-f11"], str(tmp_path / "results"))
    assert not pc.is_finished(pc.CELLS_BY_NAME["vin-news-k20-f5"], str(tmp_path / "results"))
    text = report.paper_cells_section(str(tmp_path / "results"))
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and "cell" not in line}
    # GPPN NEWS K=20 F=11: Table 2 says 99.2; Table 6 says 1/1/3/5 epochs; 3420 CPU seconds
    # in each 1800 s epoch: 1.9 cores
    assert rows["gppn-news-k20-f11"] == ["done 2/2", "NVIDIA H100 80GB HBM3", "1.0", "1.9",
                                         "93.0",
                                         "95.0 / 96.0", "99.2",
                                         "1 (1)", "1 (1)", "2 (3)", "-- (5)"]
    # VIN NEWS K=20 F=5: Table 2 93.9; Table 6 1/6/17/-- (never reached)
    # another learning rate: the paper's Table 9 cell (VIN NEWS at 1e-2: 2.9), and no Table 6
    # epochs, which are at 1e-3
    assert rows["vin-news-k20-f5-lr0.01"][5:] == ["31.0 / 33.0", "2.9", "-- (--)", "-- (--)",
                                                 "-- (--)", "-- (--)"]
    assert rows["vin-news-k20-f5"] == ["running 1/30", "cpu", "0.5", "--", "40.0", "--", "93.9",
                                       "-- (1)", "-- (6)", "-- (17)", "-- (--)"]


def test_publish_again_copies_the_new_rows_and_keeps_the_device_record(tmp_path, monkeypatch):
    gppn = {"model": "gppn", "mechanism": "moore", "k": 30, "f": 9}
    cell = _fake_cell(tmp_path, "gppn-moore-k30-f9", gppn, 8, [0.5])
    run = tmp_path / "run" / "gppn-moore-k30-f9"
    device = cell / "device.json"
    before = device.stat().st_mtime_ns, device.stat().st_ino
    with open(run / "history.jsonl", "a") as handle:  # epoch 2 lands
        handle.write(json.dumps({"epoch": 2, "val_opt": 0.9, "wall_seconds": 900.0}) + "\n")
    pc.publish(str(run), str(cell))
    assert (cell / "history.jsonl").read_text() == (run / "history.jsonl").read_text()
    assert (device.stat().st_mtime_ns, device.stat().st_ino) == before  # the same device
    assert pc.progress_of(pc.CELLS_BY_NAME["gppn-moore-k30-f9"], str(tmp_path / "results")) \
        == ("2/8", 0.75)  # 1800 s + 900 s
    assert not [p.name for p in cell.iterdir() if p.name.startswith(".")]  # no temp files
    # resumed on another device: the record says so
    monkeypatch.setattr(pc, "device_record", lambda: {"device_kind": "NVIDIA H200"})
    pc.publish(str(run), str(cell))
    assert json.loads(device.read_text()) == {"device_kind": "NVIDIA H200"}


def test_cells_that_differ_only_in_seed_get_a_spread_row(tmp_path):
    vin = {"model": "vin", "mechanism": "news", "k": 20, "f": 5}
    for name, seed, curve, test_opt, data in [
            ("vin-news-k20-f5", 0, [0.8, 0.89], 0.90, "/a/news_15x15_25000_5000_5000_seed0.npz"),
            ("vin-news-k20-f5-seed1", 1, [0.85, 0.84], 0.86,
             "/b/news_15x15_25000_5000_5000_seed0.npz"),  # another checkout, the same file
            ("vin-news-k20-f5-seed2", 2, [0.87], 0.88, "/a/news_15x15_25000_5000_5000_seed0.npz"),
    ]:
        # seed 2 is written as the current code writes a record (with its format entry and
        # a default spelled out); the others as before that entry existed: one group still
        _fake_cell(tmp_path, name, vin, 30, curve, {"test_opt": test_opt, "test_suc": 0.9},
                   seed=seed, data=data,
                   config_extra={"format": 1, "batch_size": 32} if seed == 2 else None)
    # not in the group: another learning rate, another dataset, one still running
    _fake_cell(tmp_path, "vin-news-k20-f5-lr0.01-seed1", vin, 30, [0.1],
               {"test_opt": 0.03, "test_suc": 0.03}, lr=1e-2, seed=1)
    _fake_cell(tmp_path, "vin-news-k20-f5-seed3-authorsdata", vin, 30, [0.5],
               {"test_opt": 0.5, "test_suc": 0.5}, seed=3, data="/a/authors_news.npz")
    _fake_cell(tmp_path, "vin-news-k20-f5-seed4", vin, 30, [0.2], seed=4)
    text = report.paper_cells_section(str(tmp_path / "results"))
    spread = text[text.index("### Seed spread"):]
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in spread.splitlines()
            if line.startswith("| vin")]
    # test 90 / 86 / 88: mean 88, sample std 2; best validation 89 / 85 / 87: 87 +- 2;
    # the paper's Table 5, VIN NEWS K=20, validation: 94.3 +- 0.8
    assert rows == [["vin-news-k20-f5, vin-news-k20-f5-seed1, vin-news-k20-f5-seed2", "0, 1, 2",
                     "90.0 / 86.0 / 88.0", "88.0 ± 2.0", "87.0 ± 2.0", "94.3 ± 0.8"]]


def test_cells_at_table_10s_widths_are_set_beside_table_10(tmp_path):
    half = {"l_h": 75, "l_q": 300}
    gppn = {"model": "gppn", "mechanism": "news", "k": 20, "f": 11, **half}
    hyper = {"model": "hypervin", "mechanism": "news", "k": 20, "f": 3, **half}
    _fake_cell(tmp_path, "gppn-news-k20-f11-lh75-lq300", gppn, 30, [0.6, 0.8, 0.91, 0.96],
               {"test_opt": 0.97, "test_suc": 0.98})
    for seed, test_opt in ((0, 0.98), (1, 0.70), (2, 0.86)):
        name = "hypervin-news-k20-f3" + (f"-seed{seed}" if seed else "") + "-lh75-lq300"
        _fake_cell(tmp_path, name, hyper, 30, [0.5, test_opt], {"test_opt": test_opt,
                                                              "test_suc": test_opt}, seed=seed)
    # the same K and F at the main widths, and Table 10's widths at another F: Table 2's
    # numbers, or none, never Table 10's
    _fake_cell(tmp_path, "gppn-news-k20-f11", {**gppn, "l_h": 150, "l_q": 600}, 8, [0.8],
               {"test_opt": 0.97, "test_suc": 0.98})
    _fake_cell(tmp_path, "gppn-news-k20-f9-lh75-lq300", {**gppn, "f": 9}, 30, [0.8])
    text = report.paper_cells_section(str(tmp_path / "results"))
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and "cell" not in line}
    # Table 10 (7 runs): GPPN 98.9, Hyper-VIN 75.1; Table 6's epochs are at the main widths
    assert rows["gppn-news-k20-f11-lh75-lq300"][6:] == ["98.9", "1 (--)", "2 (--)", "3 (--)",
                                                      "4 (--)"]
    assert rows["hypervin-news-k20-f3-seed1-lh75-lq300"][6] == "75.1"
    assert rows["gppn-news-k20-f11"][6:8] == ["99.2", "1 (1)"]  # Table 2 and Table 6
    assert rows["gppn-news-k20-f9-lh75-lq300"][6] == "--"
    spread = text[text.index("### Seed spread"):]
    spread_rows = [[c.strip() for c in line.split("|")[1:-1]] for line in spread.splitlines()
                   if line.startswith("| hypervin")]
    # test 98 / 70 / 86: mean 84.7, sample std 14.0; validation the same; Table 10 75.1 ± 11.4
    assert spread_rows == [["hypervin-news-k20-f3-lh75-lq300, hypervin-news-k20-f3-seed1-lh75-"
                            "lq300, hypervin-news-k20-f3-seed2-lh75-lq300", "0, 1, 2",
                            "98.0 / 70.0 / 86.0", "84.7 ± 14.0", "84.7 ± 14.0", "75.1 ± 11.4"]]


def test_cells_at_table_4s_sizes_are_set_beside_table_4(tmp_path):
    vin = {"model": "vin", "mechanism": "news", "k": 20, "f": 5}
    gppn = {"model": "gppn", "mechanism": "news", "k": 20, "f": 11}
    for name, planner in (("vin-news-k20-f5-n10k", vin), ("gppn-news-k20-f11-n10k", gppn),
                          ("vin-news-k10-f5-n10k", {**vin, "k": 10})):
        cell = pc.Cell(planner["model"], "news", planner["k"], planner["f"], 30, "",
                       train=10000)
        assert cell.name == name
        _fake_cell(tmp_path, name, planner, 30, [0.6, 0.8, 0.91, 0.96],
                   {"test_opt": 0.9, "test_suc": 0.91}, data="/d/" + pc.dataset_file(cell))
    text = report.paper_cells_section(str(tmp_path / "results"))
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and "cell" not in line}
    # Table 4, N=10k at the best (K, F): VIN 90.3, GPPN 97.8; Table 6's epochs are at 25k;
    # VIN at K=10 is not Table 4's cell
    assert rows["vin-news-k20-f5-n10k"][6:] == ["90.3", "1 (--)", "2 (--)", "3 (--)", "4 (--)"]
    assert rows["gppn-news-k20-f11-n10k"][6] == "97.8"
    assert rows["vin-news-k10-f5-n10k"][6] == "--"
    assert pc.train_size_of("/d/news_15x15_100000_10000_10000_seed0.npz") == 100000
    assert pc.train_size_of("/d/authors_moore_15x15_10000_2000_2000_seed3.npz") == 10000
    assert pc.train_size_of(None) == 25000


def test_28x28_cells_are_set_beside_the_maze_size_table(tmp_path):
    vin = {"model": "vin", "mechanism": "news", "k": 56, "f": 5}
    gppn = {"model": "gppn", "mechanism": "news", "k": 56, "f": 11}
    curve = [0.6, 0.8, 0.91, 0.96]
    for name, planner, summary in (
            ("vin-news-k56-f5-m28", vin, {"test_opt": 0.9, "test_suc": 0.91,
                                          "epochs_done": 100, "diverged": False}),
            # a time budget stopped it after 4 of its 100 epochs: a summary of the 4
            ("gppn-news-k56-f11-m28", gppn, {"test_opt": 0.95, "test_suc": 0.96,
                                             "epochs_done": 4, "diverged": False}),
            ("gppn-news-k14-f11-m28", {**gppn, "k": 14}, None),
            ("gppn-news-k56-f9-m28", {**gppn, "f": 9}, None)):  # not the best F at 15x15
        cell = pc.Cell(planner["model"], "news", planner["k"], planner["f"], 100, "", size=28)
        assert cell.name == name
        done = summary["epochs_done"] if summary else len(curve)
        _fake_cell(tmp_path, name, planner, 100, (curve + [0.96] * 96)[:done], summary,
                   size=28, data="/d/" + pc.dataset_file(cell))
    text = report.paper_cells_section(str(tmp_path / "results"))
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith("| ") and "cell" not in line}
    # the maze-size table at m = 28: VIN NEWS 93.0, GPPN NEWS 98.3 (the best of its K sweep);
    # no Table 6 epochs (15x15 only), not Table 2's numbers
    assert rows["vin-news-k56-f5-m28"][0] == "done 100/100"
    assert rows["vin-news-k56-f5-m28"][5:] == ["90.0 / 91.0", "93.0", "1 (--)", "2 (--)",
                                              "3 (--)", "4 (--)"]
    assert rows["gppn-news-k56-f11-m28"][0] == "4 of 100 epochs"
    assert rows["gppn-news-k56-f11-m28"][5:7] == ["95.0 / 96.0", "98.3"]
    assert rows["gppn-news-k14-f11-m28"][0] == "running 4/100"
    assert rows["gppn-news-k14-f11-m28"][6] == "98.3"
    assert rows["gppn-news-k56-f9-m28"][6] == "--"
    assert "-m28: 28x28" in text
    results = str(tmp_path / "results")
    assert pc.is_finished(pc.CELLS_BY_NAME["vin-news-k56-f5-m28"], results)
    assert not pc.is_finished(pc.CELLS_BY_NAME["gppn-news-k56-f11-m28"], results)
    assert pc.progress_of(pc.CELLS_BY_NAME["gppn-news-k56-f11-m28"], results)[0] == "4/100"


def test_cut_short_by_epochs_done():
    assert pc.cut_short({"epochs_done": 4, "diverged": False}, 100)
    assert not pc.cut_short({"epochs_done": 100, "diverged": False}, 100)
    assert not pc.cut_short({"epochs_done": 4, "diverged": True}, 100)  # it ended there
    assert not pc.cut_short({"test_opt": 0.9}, 100)  # written before epochs_done was


def test_a_size_outside_table_4_is_named():
    with pytest.raises(ValueError, match="train=5000: Table 4's sizes are"):
        pc.Cell("vin", "news", 20, 5, 30, "", train=5000)


def test_reduced_presets_are_labelled_in_the_report(tmp_path):
    table = tmp_path / "2d-varying-k" / "cpu"
    table.mkdir(parents=True)
    (table / "table.md").write_text("# Table 2\n\n**Preset: `cpu`.** note\n\n| a |\n|---|\n")
    (table / "result.json").write_text(json.dumps({"experiment": "2d-varying-k",
                                                   "title": "Table 2", "preset": "cpu"}))
    (tmp_path / "CONCLUSIONS.md").write_text("# Conclusions\n\nGPPN wins.\n")
    assert report.main(["--out", str(tmp_path)]) == 0
    text = (tmp_path / "REPORT.md").read_text()
    assert text.index("GPPN wins.") < text.index("## Table 2")
    assert text.index("**Preset: `cpu`.**") < text.index("A different experiment")
    assert text.index("A different experiment") < text.index("| a |")


@pytest.mark.parametrize("argv", [["--list"]])
def test_list_marks_finished_cells(tmp_path, capsys, argv):
    assert pc.main([*argv, "--results", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(pc.CELLS) and all(line.startswith("todo") for line in lines)
    # one cell finished in 2 epochs of 1800 s, one with 1 of its 30 epochs published
    gppn = {"model": "gppn", "mechanism": "news", "k": 20, "f": 11}
    vin = {"model": "vin", "mechanism": "news", "k": 20, "f": 5}
    _fake_cell(tmp_path, "gppn-news-k20-f11", gppn, 2, [0.8, 0.9], {"test_opt": 0.9})
    _fake_cell(tmp_path, "vin-news-k20-f5", vin, 30, [0.4])
    assert pc.main([*argv, "--results", str(tmp_path / "results")]) == 0
    rows = {line.split()[1]: line.split()[0] + " " + " ".join(line.split()[2:5])
            for line in capsys.readouterr().out.splitlines()}
    assert rows["gppn-news-k20-f11"] == "done 8 epochs 1.0"
    assert rows["vin-news-k20-f5"] == "1/30 30 epochs 0.5"
    assert rows["gppn-moore-k30-f9"] == "todo 8 epochs --"


def test_authors_dataset_missing_says_how_to_make_it(tmp_path, capsys):
    assert pc.main(["--cells", "vin-news-k20-f5-authorsdata", "--data-dir", str(tmp_path),
                    "--runs-dir", str(tmp_path / "runs"), "--results", str(tmp_path)]) == 2
    assert "python -m experiments.studies.authors_dataset --repo" in capsys.readouterr().err


FAKE_GENERATOR = '''
import json, os, sys
import numpy as np
from utils.fake import DRAWS  # their script imports its own utils package from the checkout
out = sys.argv[sys.argv.index("--output-path") + 1]
np.savez(out, draws=np.random.rand(DRAWS))
with open(out + ".json", "w") as handle:
    json.dump({"argv": sys.argv, "cwd": os.getcwd()}, handle)
'''


def _fake_checkout(root, generator: str):
    (root / "utils").mkdir(parents=True)
    (root / "utils" / "__init__.py").write_text("")
    (root / "utils" / "fake.py").write_text("DRAWS = 4\n")
    (root / "generate_dataset.py").write_text(generator)
    return root


def test_authors_generator_runs_seeded_from_their_checkout(tmp_path):
    import os
    import sys

    import numpy as np

    from experiments.studies import authors_dataset

    repo = _fake_checkout(tmp_path / "theirs", FAKE_GENERATOR)
    before = (list(sys.argv), list(sys.path), os.getcwd())
    draws = {}
    for run, seed in (("a", 7), ("b", 7), ("c", 8)):
        out = tmp_path / f"{run}.npz"
        assert authors_dataset.main(["--repo", str(repo), "--seed", str(seed), "--size", "9",
                                     "--train-size", "10", "--out", str(out)]) == 0
        draws[run] = np.load(out)["draws"]
        assert (list(sys.argv), list(sys.path), os.getcwd()) == before
    np.testing.assert_array_equal(draws["a"], draws["b"])  # the seed fixes their global RNG
    assert not np.array_equal(draws["a"], draws["c"])
    called = json.loads((tmp_path / "a.npz.json").read_text())
    assert called["cwd"] == str(repo)
    assert "utils" not in sys.modules  # their package does not linger in this process
    assert os.path.basename(called["argv"][0]) == "generate_dataset.py"
    assert called["argv"][1:] == ["--output-path", str(tmp_path / "a.npz"),
                              "--mechanism", "news", "--maze-size", "9", "--train-size", "10",
                              "--valid-size", "5000", "--test-size", "5000"]


def test_authors_generator_errors_name_what_is_missing(tmp_path, capsys):
    from experiments.studies import authors_dataset

    assert authors_dataset.main(["--repo", str(tmp_path)]) == 2
    assert "generate_dataset.py not found" in capsys.readouterr().err
    repo = _fake_checkout(tmp_path / "theirs", "import torch_not_installed_here\n")
    assert authors_dataset.main(["--repo", str(repo), "--out", str(tmp_path / "x.npz")]) == 2
    assert "needs the module 'torch_not_installed_here'" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_host_cpu_names_the_model_and_the_widest_vector_set():
    # two processors of /proc/cpuinfo, cut down to the lines that matter
    text = ("processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 avx avx2 avx512f "
            "avx512bw\n\nprocessor\t: 1\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 avx "
            "avx2 avx512f avx512bw\n")
    assert pc.host_cpu(text) == "AMD EPYC, avx512"
    assert pc.host_cpu("model name : Intel(R) Xeon(R) CPU @ 2.20GHz\nflags : sse2 avx avx2\n") \
        == "Intel(R) Xeon(R) CPU @ 2.20GHz, avx2"
    assert pc.host_cpu("") == "unknown, unknown"


def test_the_report_names_the_host_cpu_of_a_cpu_cell(tmp_path):
    vin = {"model": "vin", "mechanism": "news", "k": 20, "f": 5}
    cell = _fake_cell(tmp_path, "vin-news-k20-f5", vin, 30, [0.4])
    (cell / "device.json").write_text(json.dumps(
        {"backend": "cpu", "device_kind": "cpu", "host_cpu": "AMD EPYC, avx512"}))
    text = report.paper_cells_section(str(tmp_path / "results"))
    row = next(line for line in text.splitlines() if line.startswith("| vin-news-k20-f5 "))
    assert row.split("|")[3].strip() == "cpu (AMD EPYC, avx512)"
