"""The plot helpers draw what they are given: axes and images counted, data read back."""

import jax
import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest

from jgppn import generate_mazes, optimal_actions, optimal_distances
from jgppn.analysis import plot

matplotlib.use("Agg")  # headless, whatever the environment says


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def maze_and_goal():
    mazes, goal_maps = generate_mazes(jax.random.key(3), 1, 9, "news")
    return np.asarray(mazes[0]), np.asarray(goal_maps[0])


def _images(ax):
    return [np.asarray(im.get_array()) for im in ax.get_images()]


def test_draw_maze_and_values_show_their_inputs(maze_and_goal):
    maze, goal_map = maze_and_goal
    ax = plot.draw_maze(maze, goal_map, title="m")
    np.testing.assert_array_equal(_images(ax)[0], maze)
    (line,) = ax.get_lines()
    goal = np.argwhere(goal_map > 0)[0]
    assert (line.get_xdata()[0], line.get_ydata()[0]) == (goal[2], goal[1])

    distances = np.asarray(optimal_distances("news", maze[None], goal_map[None]))[0, 0]
    ax = plot.draw_values(maze, distances, goal_map)
    shown = np.ma.filled(_images(ax)[0], np.nan)
    np.testing.assert_array_equal(shown[maze > 0], distances[maze > 0])
    assert np.isnan(shown[maze == 0]).all()
    assert len(ax.figure.axes) == 2  # the map and its colour bar


def test_nonoptimal_states_and_error_map(maze_and_goal):
    maze, goal_map = maze_and_goal
    best = np.asarray(optimal_actions(jax.random.key(0), "news", maze[None], goal_map[None]))
    assert not plot.nonoptimal_states("news", maze[None], goal_map[None], best).any()

    distances = np.asarray(optimal_distances("news", maze[None], goal_map[None]))[0, 0]
    far = np.unravel_index(np.argmax(np.where(maze > 0, distances, -1)), maze.shape)
    worse = best.copy()
    worse[0, 0][far] = (best[0, 0][far] + 1) % 4  # the farthest cell has a single best move
    wrong = plot.nonoptimal_states("news", maze[None], goal_map[None], worse)
    assert wrong[0, 0][far] and not wrong[0, 0][maze == 0].any()

    ax = plot.draw_policy_errors(maze, goal_map, worse[0], "news")
    red = np.ma.filled(_images(ax)[1], np.nan)
    np.testing.assert_array_equal(red == 1.0, wrong[0, 0])
    assert f"{int(wrong.sum())} red" in ax.get_title()
    arrows = [c for c in ax.get_children() if isinstance(c, matplotlib.text.Annotation)]
    assert len(arrows) == int((maze > 0).sum())


def test_image_grid_axes_data_and_shared_scale(maze_and_goal):
    maze, goal_map = maze_and_goal
    maps = np.random.default_rng(0).normal(size=(7, *maze.shape))
    fig = plot.image_grid(maps, maze, columns=5, goal=goal_map, shared_scale=True,
                          titles=[str(i) for i in range(7)], suptitle="grid")
    panels, colorbar = fig.axes[:10], fig.axes[10:]
    assert len(panels) == 10 and len(colorbar) == 1
    for i, ax in enumerate(panels[:7]):
        shown = np.ma.filled(_images(ax)[0], np.nan)
        np.testing.assert_array_equal(shown[maze > 0], maps[i][maze > 0])
        assert _images(ax)[0].shape == maze.shape and ax.get_title() == str(i)
    limits = {ax.get_images()[0].get_clim() for ax in panels[:7]}
    assert limits == {(maps[:, maze > 0].min(), maps[:, maze > 0].max())}
    assert all(not ax.axison for ax in panels[7:])

    plain = plot.image_grid(maps[:3], columns=3)
    assert len(plain.axes) == 3
    np.testing.assert_array_equal(_images(plain.axes[2])[0], maps[2])


def test_first_principal_component_recovers_a_rank_one_signal():
    rng = np.random.default_rng(1)
    amplitude = rng.normal(size=(4, 6, 6))
    direction = rng.normal(size=8)
    maps = amplitude[..., None] * direction + 3.0  # [4, 6, 6, 8]
    projection = plot.first_principal_component(maps)
    assert projection.shape == (4, 6, 6)
    corr = np.corrcoef(projection.ravel(), amplitude.ravel())[0, 1]
    assert abs(corr) > 1 - 1e-9
    flat = projection.ravel()
    assert flat[np.argmax(np.abs(flat))] > 0

    mask = np.zeros((6, 6), bool)
    mask[1:5, 1:5] = True
    masked = plot.first_principal_component(maps, mask=mask)
    assert abs(np.corrcoef(masked[:, mask].ravel(), amplitude[:, mask].ravel())[0, 1]) > 1 - 1e-9


def test_receptive_field_grid(maze_and_goal):
    maze, goal_map = maze_and_goal
    influence = np.random.default_rng(2).random((2, 3, *maze.shape)) > 0.5
    radii = [[1, 2, 3], [2, 4, 6]]
    fig = plot.receptive_field_grid(influence.astype(float), maze, goal_map, radii,
                                    row_labels=["F=3", "F=5"], col_labels=["a", "b", "c"])
    assert len(fig.axes) == 6
    goal = np.argwhere(goal_map > 0)[0]
    for index, ax in enumerate(fig.axes):
        r, c = divmod(index, 3)
        np.testing.assert_array_equal(_images(ax)[0], influence[r, c])
        (square,) = ax.patches
        assert square.get_width() == 2 * radii[r][c] + 1
        assert square.get_xy() == (goal[2] - radii[r][c] - 0.5, goal[1] - radii[r][c] - 0.5)
    assert fig.axes[0].get_title() == "a" and fig.axes[3].get_ylabel() == "F=5"


def test_learning_curves_in_percent():
    curves = np.array([[0.1, 0.5, 0.7], [0.2, 0.4, 0.8]])
    ax = plot.plot_learning_curves(curves, labels=["a", "b"], mean_band=True)
    lines = ax.get_lines()
    assert len(lines) == 3  # two runs and the mean
    np.testing.assert_allclose(lines[0].get_ydata(), 100 * curves[0])
    np.testing.assert_allclose(lines[2].get_ydata(), 100 * curves.mean(axis=0))
    np.testing.assert_array_equal(lines[0].get_xdata(), [1, 2, 3])


def test_mean_std_and_markdown_table():
    assert plot.mean_std([0.9, 0.92, 0.94]) == "92.0 ± 2.0"
    assert plot.mean_std([0.5]) == "50.0"
    assert plot.mean_std([1.0, 3.0], scale=1.0, digits=2) == "2.00 ± 1.41"
    table = plot.markdown_table(["a", "b"], [[1, "x"], [2, "y"]])
    assert table.splitlines() == ["| a | b |", "|---|---|", "| 1 | x |", "| 2 | y |"]


def test_first_principal_component_fit_on_a_subset():
    rng = np.random.default_rng(4)
    maps = rng.normal(size=(3, 5, 5, 4))
    maps[2] = rng.normal(size=(5, 5))[..., None] * np.array([1.0, 2.0, 0.0, 0.0])
    projection = plot.first_principal_component(maps, fit_on=[2])
    direction = np.array([1.0, 2.0, 0.0, 0.0]) / np.sqrt(5)
    mean = maps[2].reshape(-1, 4).mean(axis=0)
    expected = (maps - mean) @ direction
    np.testing.assert_allclose(np.abs(projection), np.abs(expected), atol=1e-9)
