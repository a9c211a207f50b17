"""The notebooks run top to bottom headless at JGPPN_NOTEBOOK_SCALE=tiny; their helpers."""

import os

import jax
import numpy as np
import pytest

from jgppn import generate_mazes, make_planner
from jgppn.analysis.notebook import (
    ENV_VAR,
    SCALES,
    goal_influence,
    notebook_scale,
    receptive_radius,
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = os.path.join(ROOT, "notebooks")

# notebook -> strings its outputs must contain (the tables and figures it exists for)
EXPECTED = {
    "quickstart.ipynb": ["| policy | %Opt | %Suc |", "| VIN |", "| GPPN |",
                         "value iteration", "new 15x15 NEWS mazes",
                         "| gppn-news-15 (K=20, F=11) |",
                         "| vin-news-15-k10 (K=10, F=5) |", "| value iteration (K=10) |",
                         "| value iteration (K=20) |", "test %Opt", "CONVGPPN", "SYMVIN",
                         "SYMGPPN"],
    "inside_the_planner.ipynb": ["VIN K=5", "GPPN K=5"],
    "seed_sensitivity.ipynb": ["3 seeds in one program", "| model | K | seeds ok |",
                               "| VIN | 5 | 3/3 |", "| GPPN | 5 | 3/3 |", "paper val"],
}
FIGURES = {"quickstart.ipynb": 4, "inside_the_planner.ipynb": 5, "seed_sensitivity.ipynb": 1}


def test_notebook_scale_reads_the_environment_mapping():
    assert notebook_scale({}) is SCALES["small"]
    assert notebook_scale({ENV_VAR: " Tiny "}) is SCALES["tiny"]
    assert notebook_scale({ENV_VAR: "full"}).l_h == 150
    with pytest.raises(ValueError, match=ENV_VAR):
        notebook_scale({ENV_VAR: "huge"})
    tiny = SCALES["tiny"]
    config = tiny.train_config("gppn", k=3)
    assert (config.planner.k, config.planner.f, config.epochs) == (3, tiny.f_of("gppn"),
                                                                    tiny.epochs)


@pytest.mark.parametrize("model, f", [("vin", 3), ("gppn", 3), ("gppn", 5)])
def test_goal_influence_stays_inside_the_receptive_field(model, f):
    config = SCALES["tiny"].planner(model, f=f, k=4, l_h=8, l_q=8)
    mazes, goal_maps = generate_mazes(jax.random.key(5), 1, 15, "news")
    params = make_planner(config).init(jax.random.key(0), mazes, goal_maps)["params"]
    if model == "vin":  # VIN's recurrent kernel starts at zero (as the original's): fill it
        params = {**params, "w": jax.random.normal(jax.random.key(1), params["w"].shape)}
    influence = np.asarray(goal_influence(config, params, mazes[0], goal_maps[0]))
    assert influence.shape == (4, 15, 15)
    _, y, x = np.argwhere(np.asarray(goal_maps[0]) > 0)[0]
    rows, cols = np.indices((15, 15))
    chebyshev = np.maximum(abs(rows - y), abs(cols - x))
    for k in range(1, 5):
        radius = receptive_radius(config, k)
        assert not influence[k - 1][chebyshev > radius].any()
        assert influence[k - 1][chebyshev == min(radius, 14)].any() or radius > 14
        assert influence[k - 1][y, x] > 0


def _execute(name: str, cache_dir: str):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    notebook = nbformat.read(os.path.join(NOTEBOOKS, name), as_version=4)
    env = {ENV_VAR: "tiny", "JAX_PLATFORMS": "cpu",
           # notebooks train the same programs: compile each once per machine
           "JAX_COMPILATION_CACHE_DIR": cache_dir,
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    old = {key: os.environ.get(key) for key in env}
    os.environ.update(env)  # the kernel inherits this process's environment
    try:
        nbclient.NotebookClient(notebook, timeout=300, kernel_name="python3",
                                resources={"metadata": {"path": ROOT}}).execute()
    finally:
        for key, value in old.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    return notebook


def _compile_cache_dir(request, tmp_path) -> str:
    """The session's compile cache (tests/conftest.py), so that the kernels share programs with
    the rest of the suite; without one, pytest's cache folder (kept between runs), or, with
    pytest's cache plugin off (``-p no:cacheprovider``), a folder of this test's own."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    cache = getattr(request.config, "cache", None)
    if cache is not None:
        return str(cache.mkdir("jax-compilation-cache"))
    return str(tmp_path / "jax-compilation-cache")


# quick start first: inside_the_planner then reuses its compiled programs from the cache
@pytest.mark.parametrize("name", list(EXPECTED))
def test_notebook_runs_headless(name, request, tmp_path):
    notebook = _execute(name, _compile_cache_dir(request, tmp_path))
    outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") + o.get("data", {}).get("text/plain", "")
                   for o in outputs)
    for expected in EXPECTED[name]:
        assert expected in text, f"{name}: {expected!r} not in its outputs"
    figures = sum("image/png" in o.get("data", {}) for o in outputs)
    assert figures == FIGURES[name]


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_notebook_is_committed_without_outputs(name):
    nbformat = pytest.importorskip("nbformat")
    notebook = nbformat.read(os.path.join(NOTEBOOKS, name), as_version=4)
    nbformat.validate(notebook)
    for cell in notebook.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None


def test_longest_path_maze_picks_the_farthest_goal():
    from jgppn import optimal_distances
    from jgppn.analysis.notebook import longest_path_maze

    mazes, goal_maps = generate_mazes(jax.random.key(6), 6, 9, "news")
    i = longest_path_maze("news", mazes, goal_maps)
    distances = np.asarray(optimal_distances("news", mazes, goal_maps))
    longest = np.where(distances < 81, distances, 0).max(axis=(1, 2, 3))
    assert longest[i] == longest.max()
