"""What users rely on keeps working: the public names, the flat module paths of earlier
releases (``jgppn.training``, ``jgppn.mazes``, ...), every ``jgppn...`` name the README and
the notebooks use, and the ``--help`` of every documented command."""

from __future__ import annotations

import contextlib
import importlib
import importlib.resources
import io
import json
import re
from pathlib import Path

import pytest

import jgppn

ROOT = Path(__file__).resolve().parent.parent

PUBLIC = [
    "DIFFDRIVE", "Dataset", "MOORE", "Mechanism", "NEWS", "PlannerConfig", "PolicyMetrics",
    "Split", "SweepSpec", "HParams", "TrainConfig", "actions_from_logits", "build_dataset",
    "count_params", "fit", "generate_maze", "generate_mazes", "generate_mazes_and_goals",
    "get_mechanism", "load_dataset", "make_planner", "make_train", "matmul_flops",
    "optimal_action_mask", "optimal_actions", "optimal_distances", "optimal_labels",
    "policy_distances", "policy_metrics", "prepare_data", "pretrained", "pretrained_info",
    "pretrained_names", "run_sweep", "save_dataset", "sweep_train", "train_run",
    "unreachable_distance", "value_iteration_actions",
]

# The flat paths of earlier releases and where each module lives now.
FLAT = {
    "checkpoint": "io", "configio": "io", "fileio": "io", "progress": "io",
    "data": "worlds", "mazes": "worlds", "mechanisms": "worlds", "metrics": "worlds",
    "planning": "worlds", "render_text": "worlds",
    "engine": "train", "micro_batches": "train", "run": "train", "training": "train",
    "sweep": "sweeps", "sweep_flat": "sweeps", "sweep_programs": "sweeps",
    "sweep_spec": "sweeps", "sweep_summary": "sweeps", "sweep_values": "sweeps",
    "pretrained_models": "weights", "torch_checkpoint": "weights",
    "diagnostics": "analysis", "evaluate": "analysis", "flops": "analysis",
    "notebook": "analysis", "plot": "analysis", "reproduce": "analysis",
    "reproduce_tables": "analysis", "commands": "cli",
}


def test_public_names_are_unchanged_and_resolve():
    assert jgppn.__all__ == sorted(PUBLIC)
    for name in PUBLIC:
        assert getattr(jgppn, name) is not None, name
    assert callable(jgppn.pretrained) and "gppn-news-15" in jgppn.pretrained_names()


@pytest.mark.parametrize("old", sorted(FLAT))
def test_a_flat_module_path_is_the_module_it_moved_to(old):
    module = importlib.import_module(f"jgppn.{old}")
    new = f"jgppn.{FLAT[old]}.{old}"
    assert module is importlib.import_module(new)
    assert module.__name__ == module.__spec__.name == new
    assert getattr(jgppn, old) is module  # attribute access, as ``jgppn.training``
    assert jgppn.MODULE_ALIASES[f"jgppn.{old}"] == new


def test_flat_paths_in_import_statements():
    import jgppn.run
    from jgppn.mazes import generate_mazes
    from jgppn.training import make_train

    assert make_train is jgppn.make_train and generate_mazes is jgppn.generate_mazes
    assert jgppn.run.fit is jgppn.fit
    from jgppn.cli import add_training_flags, configs_from_args  # jgppn.cli, once a module

    assert add_training_flags is jgppn.cli.cli.add_training_flags
    assert configs_from_args.__module__ == "jgppn.cli.cli"
    names = sorted(p.name for p in importlib.resources.files("jgppn.pretrained_data")
                   .iterdir())
    assert "gppn-news-15.npz" in names


# ----------------------------------------------------------------------------- documents

def _code_of_notebook(path: Path) -> str:
    cells = json.loads(path.read_text())["cells"]
    return "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")


def _documents() -> dict[str, str]:
    docs = {"README.md": (ROOT / "README.md").read_text(),
            "notebooks/build_notebooks.py": (ROOT / "notebooks/build_notebooks.py").read_text()}
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        docs[f"notebooks/{path.name}"] = _code_of_notebook(path)
    return docs


def _dotted_names(text: str) -> set[str]:
    names = set(re.findall(r"(?<![\w./-])jgppn(?:\.[A-Za-z_]\w*)+", text))
    for package, imported in re.findall(r"^\s*from (jgppn(?:\.\w+)*) import ([\w, ]+)$", text,
                                        re.M):
        names |= {f"{package}.{n.split()[0]}" for n in imported.split(",") if n.strip()}
    return names


def resolve(dotted: str):
    """The object a dotted name names: the longest importable module, then attributes."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            value = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            value = getattr(value, attr)
        return value
    raise ModuleNotFoundError(dotted)


DOCUMENTED_NAMES = sorted({(name, doc) for doc, text in _documents().items()
                           for name in _dotted_names(text)})


def test_the_documents_name_things():
    """The scan finds names in the README and in every notebook."""
    docs = {doc for _, doc in DOCUMENTED_NAMES}
    assert "README.md" in docs
    assert {f"notebooks/{p.name}" for p in (ROOT / "notebooks").glob("*.ipynb")} <= docs
    assert _dotted_names("x = jgppn.train.run.fit\nfrom jgppn.worlds import mazes, data as d\n"
                         ) == {"jgppn.train.run.fit", "jgppn.worlds", "jgppn.worlds.mazes",
                               "jgppn.worlds.data"}


@pytest.mark.parametrize(("name", "doc"), DOCUMENTED_NAMES)
def test_every_name_the_readme_and_notebooks_use_resolves(name, doc):
    assert resolve(name) is not None


# ----------------------------------------------------------------------------- commands

def _documented_commands() -> list[str]:
    texts = [(ROOT / "README.md").read_text(), (ROOT / "Makefile").read_text(),
             (ROOT / "experiments" / "README.md").read_text()]
    texts += [p.read_text() for p in sorted((ROOT / "docs").rglob("*.md"))]
    texts += [p.read_text() for p in sorted((ROOT / "results_cpu").rglob("*.md"))]
    texts += [p.read_text() for p in sorted((ROOT / "notebooks").glob("*.ipynb"))]
    found = set()
    for text in texts:
        found |= set(re.findall(r"-m (jgppn(?:\.[a-z_]\w*)*|experiments(?:\.[a-z_]\w*)+)\b",
                                text))
        if re.search(r"(?m)(^|`|\$ )jgppn (data|train|evaluate|sweep)\b", text):
            found.add("jgppn")
    return sorted(found)


COMMANDS = _documented_commands()


def test_the_documented_commands_include_the_main_ones():
    assert {"experiments.demo", "experiments.gpu_check", "experiments.train",
            "experiments.run_all", "jgppn"} <= set(COMMANDS)


def _main_of(module_name: str):
    module = importlib.import_module(module_name)
    if not hasattr(module, "main") and hasattr(module, "__path__"):
        module = importlib.import_module(f"{module_name}.__main__")
    return module.main


@pytest.mark.parametrize("command", COMMANDS)
def test_every_documented_command_has_help(command):
    out = io.StringIO()
    with pytest.raises(SystemExit) as exit_, contextlib.redirect_stdout(out):
        _main_of(command)(["--help"])
    assert exit_.value.code == 0
    assert out.getvalue().startswith("usage: "), out.getvalue()[:200]


def _modules_with_main() -> list[str]:
    paths = [*(ROOT / "experiments").rglob("*.py"), *(ROOT / "jgppn").rglob("*.py")]
    return sorted(".".join(p.relative_to(ROOT).with_suffix("").parts) for p in paths
                  if re.search(r"(?m)^def main\(", p.read_text()))


@pytest.mark.parametrize("command", sorted(set(COMMANDS) | set(_modules_with_main())))
def test_every_command_opens_with_a_summary_line(command):
    """``--help`` shows a command's first docstring line as its description, so that line is a
    whole summary, with a blank line after it (PEP 257), not a sentence cut where it wraps."""
    module = importlib.import_module(command)
    lines = (module.__doc__ or "").strip().split("\n")
    assert lines[0].strip(), command
    assert len(lines) == 1 or not lines[1].strip(), f"{command}: {lines[:2]}"
