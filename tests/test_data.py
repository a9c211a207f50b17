"""Datasets: building, both file layouts, and clear errors for bad files."""

import os
import zipfile

import numpy as np
import pytest

from jgppn.worlds.data import (
    DatasetError,
    build_dataset,
    load_dataset,
    main,
    save_dataset,
    split_statistics,
)
from jgppn.worlds.metrics import policy_metrics
from tests.reference import bfs_distances


@pytest.fixture(scope="module")
def small():
    return build_dataset(0, "diffdrive", 7, 40, 10, 10, batch_size=64, progress=False)


def _keys(split):
    return {m.tobytes() + g.tobytes() for m, g in zip(split.mazes, split.goal_maps,
                                                       strict=True)}


def test_splits_have_the_requested_sizes_and_share_no_maze(small):
    assert (len(small.train), len(small.valid), len(small.test)) == (40, 10, 10)
    keys = [_keys(s) for s in (small.train, small.valid, small.test)]
    assert [len(k) for k in keys] == [40, 10, 10], "no duplicates within a split"
    assert not (keys[0] & keys[1]) and not (keys[0] & keys[2]) and not (keys[1] & keys[2])


def test_compact_dtypes_and_labels_are_optimal(small):
    split = small.train
    assert split.mazes.dtype == split.goal_maps.dtype == split.actions.dtype == np.uint8
    assert split.labels.shape == (40, 3, 4, 7, 7)
    assert np.all(split.labels.sum(axis=1) == 1)
    m = policy_metrics("diffdrive", split.mazes, split.goal_maps, split.actions)
    np.testing.assert_allclose(np.asarray(m.optimal), 1.0)
    goal = tuple(split.goals[0])
    assert split.goal_maps[0][goal] == 1
    assert bfs_distances("diffdrive", split.mazes[0], goal)[goal] == 0


def test_same_seed_same_dataset():
    a = build_dataset(3, "news", 7, 20, 5, 5, batch_size=64, progress=False)
    b = build_dataset(3, "news", 7, 20, 5, 5, batch_size=64, progress=False)
    np.testing.assert_array_equal(a.test.mazes, b.test.mazes)
    np.testing.assert_array_equal(a.train.actions, b.train.actions)


@pytest.mark.parametrize("layout", ["jgppn", "original"])
def test_round_trip(small, tmp_path, layout):
    path = tmp_path / f"d_{layout}.npz"
    save_dataset(small, path, layout=layout)
    back = load_dataset(path)
    assert (back.mechanism, back.size) == ("diffdrive", 7)
    for name in ("train", "valid", "test"):
        a, b = small.split(name), back.split(name)
        np.testing.assert_array_equal(a.mazes, b.mazes)
        np.testing.assert_array_equal(a.goal_maps, b.goal_maps)
        np.testing.assert_array_equal(a.labels, b.labels)
    assert [p.name for p in tmp_path.iterdir()] == [path.name], "no temporary file left"
    if layout == "original":
        with np.load(path) as archive:
            assert archive.files == [f"arr_{i}" for i in range(9)]
            assert archive["arr_2"].dtype == np.float64


def test_cli_build_info_and_convert(tmp_path, capsys):
    out = tmp_path / "news.npz"
    assert main(["build", "--mechanism", "news", "--size", "9", "--train", "30", "--valid",
                 "5", "--test", "5", "--seed", "1", "--out", str(out), "--quiet"]) == 0
    assert load_dataset(out, mechanism="news", size=9).train.mazes.shape == (30, 9, 9)
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "train mazes=30" in text and "G" in text
    assert main(["convert", str(out), str(tmp_path / "orig.npz"), "--layout", "original"]) == 0
    assert load_dataset(tmp_path / "orig.npz").valid.mazes.shape == (5, 9, 9)


def test_statistics_match_a_by_hand_count(small):
    stats = split_statistics("diffdrive", small.valid)
    assert stats["mazes"] == 10 and stats["labels_optimal_fraction"] == 1.0
    free = small.valid.mazes[:, 1:-1, 1:-1].mean()
    assert stats["free_fraction_interior"] == pytest.approx(free)


# ------------------------------------------------------------------------- bad files

def _original_arrays(small):
    arrays = {}
    for i, name in enumerate(("train", "valid", "test")):
        split = small.split(name)
        arrays[f"arr_{3 * i}"] = split.mazes.astype(float)
        arrays[f"arr_{3 * i + 1}"] = split.goal_maps.astype(float)
        arrays[f"arr_{3 * i + 2}"] = split.labels.astype(float)
    return arrays


@pytest.mark.parametrize("damage,message", [
    (lambda a: a.update(arr_5=a["arr_5"][:, :2]), r"arr_5 \(valid labels\) has shape"),
    (lambda a: a.update(arr_2=a["arr_2"] * 2), r"arr_2 \(train labels\) is not all 0/1"),
    (lambda a: a.update(arr_8=np.zeros_like(a["arr_8"])), "is not one-hot at every state"),
    (lambda a: a.update(arr_4=np.zeros_like(a["arr_4"])), "exactly one goal per maze"),
    (lambda a: a.update(arr_0=a["arr_0"][:, :5]), r"arr_0 \(train mazes\) has shape"),
    (lambda a: a.update(arr_2=a["arr_2"][:, :, :3]), "no mechanism has 3 actions and 3"),
    (lambda a: a.pop("arr_7"), "neither layout"),
])
def test_bad_original_files_name_file_and_problem(small, tmp_path, damage, message):
    arrays = _original_arrays(small)
    damage(arrays)
    path = tmp_path / "bad.npz"
    np.savez_compressed(path, **arrays)
    with pytest.raises(DatasetError, match=message) as err:
        load_dataset(path)
    assert str(path) in str(err.value)


def test_truncated_and_garbage_files(small, tmp_path):
    good = tmp_path / "good.npz"
    save_dataset(small, good)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: os.path.getsize(good) // 2])
    with pytest.raises(DatasetError, match="truncated.npz: not a readable .npz dataset"):
        load_dataset(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(DatasetError, match="garbage.npz: not a readable"):
        load_dataset(garbage)
    with pytest.raises(DatasetError, match="missing.npz: no such dataset file"):
        load_dataset(tmp_path / "missing.npz")


def test_corrupt_member_is_reported(small, tmp_path):
    path = tmp_path / "flipped.npz"
    save_dataset(small, path)
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("train_actions.npy")
    start = info.header_offset + 30 + len(info.filename) + 20
    raw[start:start + 64] = bytes(64)
    path.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="flipped.npz"):
        load_dataset(path)


def test_mismatched_expectations(small, tmp_path):
    path = tmp_path / "dd.npz"
    save_dataset(small, path)
    with pytest.raises(DatasetError, match="for mechanism 'diffdrive', expected 'news'"):
        load_dataset(path, mechanism="news")
    with pytest.raises(DatasetError, match="are 7x7, expected 15x15"):
        load_dataset(path, size=15)


def test_jgppn_layout_checks_actions_and_goals(small, tmp_path):
    path = tmp_path / "own.npz"
    save_dataset(small, path)
    with np.load(path) as archive:
        arrays = dict(archive)
    arrays["test_actions"] = arrays["test_actions"] + 5
    np.savez_compressed(tmp_path / "bad_actions.npz", **arrays)
    with pytest.raises(DatasetError, match=r"test actions are not all in \[0, 3\)"):
        load_dataset(tmp_path / "bad_actions.npz")


def test_cli_reports_errors_without_traceback(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.npz")]) == 2
    assert "nope.npz: no such dataset file" in capsys.readouterr().err
    assert main(["build", "--size", "3", "--out", str(tmp_path / "x.npz"), "--quiet"]) == 2
    assert "size must be an integer >= 5, got 3" in capsys.readouterr().err
