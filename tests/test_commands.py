"""The ``jgppn`` command (jgppn.cli.commands): its subcommands in-process, a tiny dataset build,
training run, evaluation and sweep, and what an installed user's imports pull in."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from jgppn.cli import commands

ROOT = Path(__file__).resolve().parents[1]
ENV = {"JAX_PLATFORMS": "cpu", "PATH": ""}


def _exit_code(argv) -> int:
    """``commands.main(argv)``'s status, whether it returns or argparse exits."""
    try:
        return commands.main(argv)
    except SystemExit as exit_:
        return exit_.code


def test_help_lists_every_subcommand(capsys):
    assert _exit_code(["--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: jgppn")
    for name in ("data", "train", "evaluate", "sweep"):
        assert f"    {name} " in text, name


@pytest.mark.parametrize("name", list(commands.COMMANDS))
def test_subcommand_help(capsys, name):
    assert _exit_code([name, "--help"]) == 0
    usage = capsys.readouterr().out
    prog = "python -m jgppn.worlds.data" if name == "data" else f"jgppn {name}"
    assert usage.startswith(f"usage: {prog}"), usage[:200]


def test_bad_flags_are_errors_not_tracebacks(tmp_path, capsys):
    assert _exit_code([]) == 2
    assert _exit_code(["train", "--out", str(tmp_path / "r"), "--bogus"]) == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err
    assert _exit_code(["evaluate"]) == 2
    assert "pass a run directory" in capsys.readouterr().err
    assert _exit_code(["sweep", str(tmp_path / "none.json"), "--out", str(tmp_path)]) == 2
    assert "cannot read it" in capsys.readouterr().err
    assert _exit_code(["sweep", str(tmp_path / "none.json"), "--out", str(tmp_path),
                       "--chunk", "0"]) == 2
    assert "--chunk" in capsys.readouterr().err


def test_data_train_evaluate_and_sweep_end_to_end(tmp_path, capsys):
    data, run, sweep_dir = tmp_path / "news7.npz", tmp_path / "run", tmp_path / "sweep"
    assert commands.main(["data", "build", "--mechanism", "news", "--size", "7", "--train",
                          "16", "--valid", "8", "--test", "8", "--out", str(data),
                          "--quiet"]) == 0
    assert data.is_file()
    # VIN: the cheapest planner to compile (the commands do not depend on the model)
    planner = ["--model", "vin", "--mechanism", "news", "--k", "3", "--f", "3", "--l-h", "4",
               "--l-q", "4"]
    assert commands.main(["train", *planner, "--epochs", "1", "--batch-size", "8",
                          "--eval-batch-size", "8", "--data", str(data), "--out", str(run),
                          "--quiet"]) == 0
    for name in ("config.json", "history.jsonl", "summary.json", "checkpoints"):
        assert (run / name).exists(), name
    assert len((run / "history.jsonl").read_text().splitlines()) == 1
    capsys.readouterr()
    assert commands.main(["evaluate", str(run), "--splits", "valid,test"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("valid  %Opt") and lines[1].startswith("test   %Opt")
    results = json.loads(lines[-1])
    assert results["data"] == str(data) and results["test"]["mazes"] == 8
    assert 0.0 <= results["test"]["opt"] <= 1.0

    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({
        "name": "tiny", "models": ["vin"], "mechanisms": ["news"], "sizes": [7], "ks": [3],
        "fs": [3], "l_hs": [4], "l_qs": [4], "seeds": 2, "epochs": 1, "batch_size": 8,
        "eval_batch_size": 8, "data": str(data)}))
    assert commands.main(["sweep", str(spec), "--out", str(sweep_dir), "--quiet"]) == 0
    assert "2 runs in 1 groups (0 read back)" in capsys.readouterr().out
    rows = (sweep_dir / "results.jsonl").read_text().splitlines()
    assert len(rows) == 2


def test_experiments_wrappers_are_the_same_commands(capsys):
    """experiments.train / experiments.evaluate: the library's commands under their names."""
    from experiments import evaluate, train
    from jgppn.analysis import evaluate as library

    for module, name in ((train, "train"), (evaluate, "evaluate")):
        with pytest.raises(SystemExit) as exit_:
            module.main(["--help"])
        assert exit_.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: python -m experiments.{name}")
    assert evaluate.evaluate_run is library.evaluate_run


def test_the_wheel_ships_jgppn_and_its_command_only():
    """Package discovery leaves the checkout's ``experiments`` out; ``jgppn`` is a script."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["scripts"] == {"jgppn": "jgppn.cli.commands:main"}
    include = project["tool"]["setuptools"]["packages"]["find"]["include"]
    assert include == ["jgppn", "jgppn.*"]


def _python(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True,
                          timeout=300, env=ENV, cwd=ROOT)


@pytest.mark.parametrize("module", ["jgppn", "jgppn.worlds.data", "jgppn.data", "jgppn.doom"])
def test_python_dash_m_runs_without_a_runpy_warning(module):
    out = _python("-W", "error", "-m", module, "--help")
    assert out.returncode == 0, out.stderr
    assert "RuntimeWarning" not in out.stderr and out.stdout.startswith("usage:")


def test_low_layers_import_neither_orbax_nor_matplotlib():
    """A fresh interpreter: the maze, planning and data layers (and the command module
    itself) leave checkpointing, plotting and the training loop unimported."""
    code = ("import sys\n"
            "import jgppn.worlds.mazes, jgppn.worlds.mechanisms, jgppn.worlds.planning\n"
            "import jgppn.worlds.metrics, jgppn.worlds.data\n"
            "import jgppn.cli.commands\n"
            "print([m for m in sys.modules if m.split('.')[0] in ('orbax', 'matplotlib', "
            "'optax') or m in ('jgppn.train.training', 'jgppn.train.run', "
            "'jgppn.io.checkpoint')])\n")
    out = _python("-c", code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout


def test_wrappers_of_the_checkout_need_no_installed_experiments():
    """``python -m experiments.X`` from the repository root finds the checkout's package
    (the current directory is on sys.path), whatever the installed wheel holds."""
    out = _python("-c", "import experiments, os; print(os.path.dirname(experiments.__file__))")
    assert out.returncode == 0, out.stderr
    assert Path(out.stdout.strip()) == ROOT / "experiments"
