"""experiments.paper.<table> end to end at the smoke preset, and the pure helpers of
jgppn.analysis.reproduce."""

from __future__ import annotations

import hashlib
import json
import os
import re

import pytest

from experiments.paper.tables import STEPS
from jgppn.analysis import reproduce as rp

# one xdist worker for the whole file (the Makefile's --dist loadgroup): the smoke fixture
# below runs every experiment, which two workers would otherwise each run again
pytestmark = pytest.mark.xdist_group("reproduce-smoke")

MODULES = STEPS  # (results directory, module), in run_all's order (shared runs first)
FIGURES = {"2d-varying-maze-size": ["curves.png"], "2d-varying-train-size": ["curves.png"],
           "sensitivity": ["sensitivity.png"], "stability": ["curves-news.png"],
           "size-generalisation": ["generalisation.png"], "variance": ["curves.png"]}


def _main(module: str):
    import importlib

    return importlib.import_module(f"experiments.paper.{module}").main


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """Every module's smoke preset, run once into one results root."""
    root = tmp_path_factory.mktemp("reproduce")
    out, data = str(root / "results"), str(root / "data")
    common = ["--preset", "smoke", "--out", out, "--data-dir", data, "--quiet"]
    codes = {name: _main(module)(common) for name, module in MODULES}
    return {"out": out, "data": data, "common": common, "codes": codes}


def _numbers(text: str) -> list[float]:
    return [float(v) for v in re.findall(r"(?<![\w.])\d+\.\d(?![\d])", text)]


@pytest.mark.parametrize("name", [n for n, _ in MODULES])
def test_smoke_outputs(smoke, name):
    assert smoke["codes"][name] == 0
    out_dir = os.path.join(smoke["out"], name, "smoke")
    with open(os.path.join(out_dir, "result.json")) as handle:
        result = json.load(handle)
    assert result["experiment"] == name and result["preset"] == "smoke"
    assert result["cells"], "no cells"
    assert "smoke preset" in result["note"]
    with open(os.path.join(out_dir, "table.md")) as handle:
        text = handle.read()
    assert text.startswith("# ") and "Preset: `smoke`" in text
    assert "|---|" in text
    if name == "2d-learning-speed":  # epochs, not percentages: the paper's within 1..30
        numbers = [int(v) for v in re.findall(r"\((\d+)\)", text)]
        assert numbers and all(1 <= v <= 30 for v in numbers), numbers
    else:
        numbers = _numbers(text)
        assert numbers and all(0.0 <= v <= 100.0 for v in numbers), numbers
    for figure in FIGURES.get(name, []):
        path = os.path.join(out_dir, figure)
        assert f"]({figure})" in text
        with open(path, "rb") as handle:
            assert handle.read(8) == b"\x89PNG\r\n\x1a\n"
        assert os.path.getsize(path) > 5000


def test_paper_values_sit_next_to_ours(smoke):
    """A cell of each table that the paper has carries the paper's number."""
    tables = rp.load_paper_tables()
    result = json.load(open(os.path.join(smoke["out"], "2d-varying-f", "smoke",
                                         "result.json")))
    cell = next(c for c in result["cells"] if (c["model"], c["F"]) == ("vin", 3))
    assert cell["paper_opt"] == 93.4 == rp.paper_value(tables, "table:2d-varying-f", model="vin",
                                                       F=3, mechanism="news")
    assert 0.0 <= cell["opt"]["mean"] <= 100.0
    text = open(os.path.join(smoke["out"], "lr", "smoke", "table.md")).read()
    assert "(92.0)" in text and "(99.0)" in text  # Table 9, NEWS, lr 1e-3
    text = open(os.path.join(smoke["out"], "hypervin", "smoke", "table.md")).read()
    assert "75.1 ± 11.4" in text and "Value Iteration" in text
    result = json.load(open(os.path.join(smoke["out"], "2d-learning-speed", "smoke",
                                         "result.json")))
    assert {(c["model"], c["threshold"]): c["paper_epochs"] for c in result["cells"]}[
        ("vin", 90)] == 17


def test_rerun_skips_cached_cells(smoke):
    for name, module in (("2d-varying-k-f", "varying_k_f"),
                         ("size-generalisation", "size_generalisation")):
        assert _main(module)(smoke["common"]) == 0
        result = json.load(open(os.path.join(smoke["out"], name, "smoke", "result.json")))
        assert result["groups_run"] == 0 and result["groups_skipped"] > 0


def test_shared_runs_are_trained_once(smoke):
    """Tables built on the same runs (K x F sweep; best setting) read them back."""
    for name in ("2d-varying-k", "2d-varying-f", "sensitivity", "stability"):
        result = json.load(open(os.path.join(smoke["out"], name, "smoke", "result.json")))
        assert result["groups_run"] == 0, name
    result = json.load(open(os.path.join(smoke["out"], "2d-varying-train-size", "smoke",
                                         "result.json")))
    assert result["groups_skipped"] == 2  # the learning-speed runs


def test_report_gathers_everything(smoke):
    from experiments import report

    assert report.main(["--out", smoke["out"]]) == 0
    text = open(os.path.join(smoke["out"], "REPORT.md")).read()
    for name, _ in MODULES:
        assert f"{name}/smoke" in text
    assert "![sensitivity.png](sensitivity/smoke/sensitivity.png)" in text
    assert text.count("`smoke`") >= len(MODULES)


def test_bad_input_is_one_clear_error(capsys, tmp_path):
    from experiments import report, run_all
    from experiments.paper import varying_k
    assert varying_k.main(["--preset", "huge", "--out", str(tmp_path)]) == 2
    assert "unknown preset 'huge'" in capsys.readouterr().err
    assert run_all.main(["--preset", "smoke", "--only", "table-99"]) == 2
    assert "unknown table(s) ['table-99']" in capsys.readouterr().err
    assert report.main(["--out", str(tmp_path), "--presets", "tiny"]) == 2
    assert varying_k.main(["--preset", "smoke", "--chunk", "zero"]) == 2
    assert "--chunk" in capsys.readouterr().err
    assert not os.listdir(tmp_path)


def test_report_lists_an_epochs_variant_with_its_preset(tmp_path):
    """doom3d --epochs N writes preset <name>-e<N>: `--presets cpu` reports it after cpu."""
    from experiments import report
    from experiments.paper import doom3d
    cpu = doom3d.PRESETS["cpu"]
    for preset in (doom3d.with_epochs(cpu, 100), cpu, doom3d.with_epochs(cpu, 80)):
        doom3d.write_report_files(preset, [], str(tmp_path))
    foreign = dict(doom3d.PRESETS["smoke"].__dict__, name="mine-e5")  # not a known preset
    doom3d.write_report_files(doom3d.Preset(**foreign), [], str(tmp_path))
    assert report.main(["--out", str(tmp_path), "--presets", "cpu"]) == 0
    text = (tmp_path / "REPORT.md").read_text()
    dirs = re.findall(r"\| (3d-results/[\w-]+) \|", text)
    assert dirs == ["3d-results/cpu", "3d-results/cpu-e80", "3d-results/cpu-e100"]
    assert "preset `cpu-e80`" in text and "mine-e5" not in text
    assert [rp.base_preset(n) for n in ("cpu", "cpu-e80", "paper-e3", "mine-e5", "cpu-e0",
                                        "cpu-e")] == ["cpu", "cpu", "paper", "mine-e5",
                                                      "cpu-e0", "cpu-e"]
    assert rp.epochs_variant("cpu", 80) == "cpu-e80"


# ----------------------------------------------------------------------------- pure helpers

def test_top_n_curve_by_hand():
    assert rp.top_n_curve([50.0, None, 90.0, 70.0, 10.0]) == pytest.approx(
        [90.0, 80.0, 70.0, 55.0])
    assert rp.top_n_curve([None]) == []


def test_aggregate_and_select_best():
    rows = [{"k": 5, "f": 3, "test_opt": 0.5, "best_val_opt": 0.6, "diverged": False},
            {"k": 5, "f": 3, "test_opt": 0.7, "best_val_opt": 0.8, "diverged": False},
            {"k": 5, "f": 5, "test_opt": 0.9, "best_val_opt": 0.1, "diverged": False},
            {"k": 5, "f": 7, "test_opt": 0.0, "best_val_opt": 0.0, "diverged": True}]
    entries = rp.aggregate(rows, ("k", "f"), ("test_opt", "best_val_opt"))
    assert [(e["f"], e["runs"], e["diverged"]) for e in entries] == [(3, 2, 0), (5, 1, 0),
                                                                     (7, 1, 1)]
    assert entries[0]["test_opt"]["mean"] == pytest.approx(60.0)
    assert entries[0]["test_opt"]["std"] == pytest.approx(14.1421356)
    assert entries[1]["test_opt"]["std"] is None and entries[2]["test_opt"]["mean"] is None
    (best,) = rp.select_best(entries, ("k",))
    assert best["f"] == 3  # by validation, not by test
    assert rp.top_n_curve(e["test_opt"]["mean"] for e in entries) == pytest.approx([90, 75])


def test_markdown_formatting():
    assert rp.fmt(None) == "--" and rp.fmt(93.44) == "93.4"
    assert rp.fmt_stat({"mean": 93.44, "std": 1.26}) == "93.4 ± 1.3"
    assert rp.fmt_stat({"mean": 93.44, "std": None}) == "93.4"
    assert rp.fmt_stat({"mean": None, "std": None}) == "--"
    assert rp.pair("91.0", 93.9) == "91.0 (93.9)" and rp.pair("--", None) == "-- (--)"
    assert rp.pm(75.1, 11.4) == "75.1 ± 11.4"
    assert rp.markdown_table(["a", "b"], [[1, "x"]]) == "| a | b |\n|---|---|\n| 1 | x |\n"
    text = rp.document("T", "cpu", "note.", "body", ["f.png"])
    assert text == "# T\n\n**Preset: `cpu`.** note.\n\nbody\n\n![f.png](f.png)\n"


def test_paper_lookups_and_spec_keys():
    tables = rp.load_paper_tables()
    assert rp.paper_best_kf(tables, "vin", "news") == (20, 5)
    assert rp.paper_best_kf(tables, "gppn", "moore") in {(30, 9), (20, 9), (30, 11)}
    assert rp.paper_value(tables, "table:2d-varying-k-f", model="vin", K=30, F=9,
                          mechanism="diffdrive") is None  # diverged
    scale = rp.scale_of("smoke")
    a = rp.make_spec(scale, "x", ks=[3])
    assert rp.spec_key(a) == rp.spec_key(a.replace(data_dir="elsewhere"))
    assert rp.spec_key(a) != rp.spec_key(a.replace(epochs=2))
    assert rp.spec_key(a) != rp.spec_key(a.replace(micro_batch=4))
    # specs from before micro_batch existed keep their keys (and their cached results)
    old = {k: v for k, v in a.flat_dict().items() if k not in ("name", "data_dir", "micro_batch")}
    digest = hashlib.sha1(json.dumps(old, sort_keys=True).encode()).hexdigest()[:8]
    assert rp.spec_key(a) == f"x-{digest}"
    with pytest.raises(rp.ReproduceError, match="unknown preset"):
        rp.scale_of("medium")


def test_device_plan_fits_the_accelerator():
    from experiments.run_all import device_plan

    class Device:
        def __init__(self, platform, gib):
            self.platform, self.gib = platform, gib

        def memory_stats(self):
            return {"bytes_limit": self.gib * 2**30} if self.gib else None

    assert device_plan([Device("cpu", None)])["chunk"] == "auto"
    assert device_plan([Device("gpu", 80)] * 2) == {"platform": "gpu", "count": 2,
                                                     "memory_gib": 80.0, "chunk": "all"}
    assert device_plan([Device("gpu", 16)])["chunk"] == "4"


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_long_presets_plan_valid_specs(preset):
    """The cpu and paper presets build valid sweeps (nothing runs): grids as documented."""
    import importlib

    tables = rp.load_paper_tables()
    plans = {name: importlib.import_module(f"experiments.paper.{module}").EXPERIMENT.plan(
        preset, tables) for name, module in MODULES if name != "variance"}
    runs = {name: sum(s.num_runs() for s in plan.specs) for name, plan in plans.items()}
    for name, plan in plans.items():
        assert plan.specs and f"{preset} preset" in plan.note, name
    if preset == "paper":
        assert runs["2d-varying-k-f"] == 150 and runs["lr"] == 24
        assert runs["hypervin"] == 3 * 2 * 7 and runs["2d-varying-train-size"] == 18
        assert {s.train_size for s in plans["2d-varying-train-size"].specs} == {
            10000, 25000, 100000}
        large = [s for s in plans["2d-varying-maze-size"].specs if s.sizes == (28,)]
        assert large and all(s.ks == (14, 28, 56) and s.epochs == 100 for s in large)
        best = {(s.mechanisms[0], s.models[0]): (s.ks[0], s.fs[0])
                for s in plans["2d-learning-speed"].specs}
        assert best[("news", "vin")] == (20, 5)
    else:
        assert runs["2d-varying-k-f"] == 18 and runs["lr"] == 8 and runs["hypervin"] == 9
    from experiments.paper import variance

    assert variance.NOTES[preset].startswith(f"{preset} preset")


def test_run_all_runs_the_3d_table_with_its_own_directories(monkeypatch, tmp_path, capsys):
    from experiments import run_all
    from experiments.paper import doom3d
    seen = []

    def fake_run(preset, out, data_root, progress, results_root):
        seen.append((preset.name, out, data_root, progress, results_root))
        os.makedirs(out)
        with open(os.path.join(out, f"{preset.name}.md"), "w") as handle:
            handle.write("the 3D table\n")

    monkeypatch.setattr(doom3d, "run", fake_run)
    monkeypatch.setattr(run_all, "write_report", lambda out: None)
    out, data = str(tmp_path / "res"), str(tmp_path / "data")
    assert run_all.main(["--preset", "smoke", "--only", "3d-results", "--out", out,
                         "--data-dir", data, "--quiet"]) == 0
    assert seen == [("smoke", os.path.join(out, "3d-results"), os.path.join(data, "doom3d"),
                     False, out)]
    assert "=== 3d-results (smoke)" in capsys.readouterr().out


def test_run_all_calls_each_table_with_keywords_not_argv(monkeypatch, tmp_path, capsys):
    """The 2D tables get the preset, directories and chunk; --seeds-beyond reruns Table 5."""
    from experiments import run_all
    from experiments.paper import variance
    calls = []
    monkeypatch.setattr(run_all, "run_table", lambda *a: calls.append(("table", a)) or 0)
    monkeypatch.setattr(variance, "run", lambda *a, **k: calls.append(("variance", a, k)) or 0)
    monkeypatch.setattr(run_all, "write_report", lambda out: calls.append(("report", out)))
    out, data = str(tmp_path / "res"), str(tmp_path / "data")
    assert run_all.main(["--preset", "smoke", "--only", "2d-varying-k,variance", "--out", out,
                         "--data-dir", data, "--chunk", "2", "--seeds-beyond", "4"]) == 0
    assert calls == [("table", ("varying_k", "smoke", out, data, "2", True)),
                     ("variance", ("smoke", out, data, "2", True), {}),
                     ("variance", ("smoke", out, data, "2", True), {"seeds": 4}),
                     ("report", out)]
    assert "=== variance (smoke --seeds 4)" in capsys.readouterr().out
    monkeypatch.setattr(run_all, "run_table", lambda *a: 2)
    assert run_all.main(["--preset", "smoke", "--only", "2d-varying-k", "--out", out]) == 1
    assert "failed: 2d-varying-k" in capsys.readouterr().err
