"""Progress inside an epoch: the on_batches callback of the compiled epochs (2D, sweep, 3D),
its report schedule, the BatchProgress sink and the PlainBar fallback without tqdm.

Every epoch with progress on must compute exactly (bit for bit) what it computes with it off.
"""

import json
import re
import sys
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.doom.fit import fit_doom, stream_epoch
from jgppn.doom.training import doom_split, jit_train_epoch
from jgppn.doom.training import jit_init_state as doom_init_state
from jgppn.io import progress as progress_lib
from jgppn.io.progress import BatchProgress, PlainBar, report_every, report_points
from jgppn.models import PlannerConfig
from jgppn.sweeps import sweep as sweep_lib
from jgppn.sweeps.sweep import run_sweep
from jgppn.sweeps.sweep_spec import SweepSpec
from jgppn.train import run as run_lib
from jgppn.train.run import fit
from jgppn.train.training import (
    HParams,
    TrainConfig,
    check_hparams,
    jit_init_state,
    jit_run_epoch,
    scan_batches,
)
from tests.test_doom_model import synthetic_views, tiny_config, write_synthetic_doom_dir

# VIN: the cheapest planner to compile (the callback is the epoch's, whatever the model)
CONFIG = TrainConfig(planner=PlannerConfig(model="vin", mechanism="news", k=3, f=3, l_h=8,
                                           l_q=8),
                     epochs=2, batch_size=8, eval_batch_size=24)
HP = HParams(learning_rate=3e-3)
SPEC = {"base": {"epochs": 1, "batch_size": 16, "eval_batch_size": 32,
                 "planner": {"model": "vin", "k": 4, "f": 3, "l_h": 8, "l_q": 8}},
        "grid": {"seed": [0, 1], "learning_rate": [3e-3]},
        "data": {"size": 7, "train_size": 64, "valid_size": 24, "test_size": 24}}


class Sink:
    """A hashable on_batches sink that records what it is called with (thread-safe)."""

    def __init__(self):
        self.calls, self._lock = [], threading.Lock()

    def __call__(self, done):
        with self._lock:
            self.calls.append(np.asarray(done).tolist())


def assert_trees_equal(a, b):
    def host(x):
        if jnp.issubdtype(getattr(x, "dtype", np.float32), jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        return np.asarray(x)

    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(host(x), host(y))


def no_tqdm(monkeypatch):
    """Make ``from tqdm.auto import tqdm`` fail, as on a machine without tqdm."""
    monkeypatch.setitem(sys.modules, "tqdm.auto", None)
    monkeypatch.setitem(sys.modules, "tqdm", None)


# ----------------------------------------------------------------------------- schedule


def test_report_points_by_hand():
    assert report_points(1) == (1,)
    assert report_points(8) == tuple(range(1, 9))
    assert report_every(99) == 1 and report_every(100) == 2 and report_every(781) == 15
    assert report_points(120) == tuple(range(2, 121, 2))
    assert report_points(103) == (*range(2, 103, 2), 103)
    assert report_points(781)[-2:] == (780, 781) and len(report_points(781)) == 53


def test_epoch_timing_summaries_by_hand():
    rows = [{"wall_seconds": 1800.0}, {"wall_seconds": 900.0}, {"wall_seconds": 900.0}]
    assert run_lib.training_hours(rows) == 1.0  # 3600 s
    assert run_lib.training_mazes_per_second(rows, 25000) == 75000 / 3600
    assert run_lib.training_mazes_per_second([], 25000) is None

    class Done:
        epoch, diverged, best_epoch = 3, False, 2

    rows = [{**r, "val_opt": v} for r, v in zip(rows, (0.4, 0.8, 0.92), strict=True)]
    summary = run_lib.progress_summary(Done, rows, 25000)
    assert summary["epoch_seconds_mean"] == 1200.0
    assert summary["train_mazes_per_second"] == 75000 / 3600
    assert summary["epochs_to_reach"] == {"50": 2, "75": 2, "90": 3, "95": -1}
    assert run_lib.progress_summary(Done, [], 25000)["epoch_seconds_mean"] is None


def test_epoch_clock_counts_cpu_seconds_apart_from_waiting():
    """Work of 0.3 CPU seconds counts at least 0.3, a 0.3 s sleep next to none (both hold on
    a loaded machine: the busy loop runs until the process has used its 0.3 CPU seconds);
    cores_used is CPU over wall seconds of the rows that have cpu_seconds (old runs' have
    none)."""
    import time

    busy = run_lib.EpochClock()
    end = time.process_time() + 0.3
    while time.process_time() < end:
        pass
    busy = busy.fields(mazes=600)
    idle = run_lib.EpochClock()
    time.sleep(0.3)
    idle = idle.fields(mazes=600)
    assert set(busy) == {"wall_seconds", "cpu_seconds", "train_mazes_per_second"}
    assert busy["wall_seconds"] >= 0.3 and idle["wall_seconds"] >= 0.3
    assert busy["cpu_seconds"] >= 0.3 and idle["cpu_seconds"] < 0.1
    assert busy["train_mazes_per_second"] == 600 / busy["wall_seconds"]
    rows = [{"wall_seconds": 100.0, "cpu_seconds": 190.0}, {"wall_seconds": 300.0},
            {"wall_seconds": 100.0, "cpu_seconds": 110.0}]
    assert run_lib.cores_used(rows) == 300.0 / 200.0  # the middle row has no CPU time
    assert run_lib.cores_used(rows[1:2]) is None and run_lib.cores_used([]) is None


@pytest.mark.parametrize("num_batches", [7, 120, 103])
def test_scan_batches_is_the_scan_and_reports_the_schedule(num_batches):
    """A toy step: the same carry and outputs as lax.scan, on_batches called at the hand
    schedule (every 2 batches above 100, and after the last one) with increasing counts."""

    def step(carry, x):
        return carry * 0.5 + x.sum(), x * carry

    order = jnp.arange(num_batches * 3, dtype=jnp.float32).reshape(num_batches, 3)
    sink = Sink()
    want = jax.jit(lambda o: scan_batches(step, jnp.float32(1), o))(order)
    got = jax.jit(lambda o: scan_batches(step, jnp.float32(1), o, sink))(order)
    jax.block_until_ready(got)
    assert_trees_equal(want, got)
    every = 1 if num_batches < 100 else 2
    hand = list(range(every, num_batches + 1, every))
    if hand[-1] != num_batches:
        hand.append(num_batches)
    assert sorted(sink.calls) == hand


# ----------------------------------------------------------------------------- 2D


def test_2d_epoch_with_progress_equals_without(data):
    """jit_run_epoch with a sink: the same state and metrics bit for bit; 8 batches of 8
    mazes report 1..8; without a sink the program holds no callback."""
    hp = check_hparams(HP)
    state = jit_init_state(CONFIG, jax.random.key(0), hp, data.train)
    sink = Sink()
    plain = jit_run_epoch.lower(CONFIG, state, hp, data)
    shown = jit_run_epoch.lower(CONFIG, state, hp, data, on_batches=sink)
    assert "callback" not in plain.as_text() and "callback" in shown.as_text()
    plain, shown = plain.compile()(state, hp, data), shown.compile()(state, hp, data)
    jax.block_until_ready(shown)
    assert_trees_equal(plain, shown)
    assert sorted(sink.calls) == list(range(1, 9))


def _history(run_dir):
    with open(run_dir / "history.jsonl") as handle:
        rows = [json.loads(line) for line in handle]
    timing = ("wall_seconds", "cpu_seconds", "train_mazes_per_second")
    return [{k: v for k, v in r.items() if k not in timing} for r in rows]


def test_fit_with_progress_equals_quiet_and_prints_batches_without_tqdm(
        dataset, tmp_path, monkeypatch, capsys):
    """The 2D driver with progress (tqdm missing: PlainBar lines) writes the quiet run's
    history and selects the same parameters; quiet compiles without a callback; each epoch's
    batch bar ends at 8/8 batches with mazes/s and the time left."""
    lowered = []
    real = run_lib.jit_run_epoch

    class Spy:
        def lower(self, *args, **kwargs):
            lowered.append(kwargs.get("on_batches"))
            return real.lower(*args, **kwargs)

    monkeypatch.setattr(run_lib, "jit_run_epoch", Spy())
    quiet = fit(CONFIG, dataset, 0, tmp_path / "quiet", HP, progress=False)
    no_tqdm(monkeypatch)
    capsys.readouterr()
    shown = fit(CONFIG, dataset, 0, tmp_path / "shown", HP, progress=True)
    err = capsys.readouterr().err
    assert lowered == [None, run_lib._BATCHES]
    assert _history(tmp_path / "quiet") == _history(tmp_path / "shown")
    for key in ("best_epoch", "best_val_opt", "best_val_loss", "test_opt", "test_spl"):
        assert quiet[key] == shown[key], key
    record, config = run_lib.load_run(tmp_path / "shown")
    sample = run_lib.prepare_data(dataset).train
    assert_trees_equal(run_lib.restore_best_params(tmp_path / "quiet", config, record, sample),
                       run_lib.restore_best_params(tmp_path / "shown", config, record, sample))
    for epoch in (1, 2):
        assert re.search(rf"^epoch {epoch}: 8/8 batch in \d+ s, 0 s left \[mazes/s=[\d.]+\]$",
                         err, re.M), err
    assert re.search(r"^vin news: 2/2 epoch in ", err, re.M), err


# ----------------------------------------------------------------------------- sweep


def test_sweep_epoch_of_two_runs_with_progress_equals_without(data):
    """A group's epoch program over 2 vmapped runs (the accelerators' layout; the driver test
    below runs CPU's, one run at a time): the same stacked state and metrics bit for bit; one
    call per report point and device."""
    chunk = None
    spec = SweepSpec.from_dict(SPEC)
    config = spec.train_config(spec.groups()[0])
    mesh = sweep_lib.run_mesh()
    runs = sweep_lib.padded_count(2, mesh)
    hp = sweep_lib.stack_hparams(HP, runs)
    arrays = sweep_lib.global_arrays(sweep_lib.to_host(data), mesh, sweep_lib.P())
    run_args = sweep_lib.global_arrays((np.arange(runs, dtype=np.int32), hp), mesh,
                                       sweep_lib.P(sweep_lib.AXIS))
    state = sweep_lib.programs(config, mesh, chunk).init(run_args, arrays)
    sink = Sink()
    plain = sweep_lib.programs(config, mesh, chunk).epoch((state, run_args[1]), arrays)
    shown = sweep_lib.epoch_program(config, mesh, chunk, sink)((state, run_args[1]), arrays)
    jax.block_until_ready(shown)
    assert_trees_equal(plain, shown)
    assert sweep_lib.run_blocks(runs, mesh, chunk) == 1
    assert sweep_lib.run_blocks(8, mesh, 1) == 8 // mesh.size
    assert sweep_lib.run_blocks(6 * mesh.size, mesh, 4) == 2
    assert sorted(sink.calls) == sorted([1, 2, 3, 4] * mesh.size)


def test_sweep_driver_with_progress_equals_quiet(dataset, tmp_path, monkeypatch, capsys):
    """run_sweep with progress (tqdm missing): the quiet sweep's rows and curves exactly, the
    batch bar counting both runs' 4 batches (one run at a time on CPU); a second sweep in the
    process reuses the compiled epoch (the sink is one object)."""
    spec = SweepSpec.from_dict(SPEC)
    datasets = {("news", 7): dataset}
    quiet = run_sweep(spec, tmp_path / "quiet", datasets=datasets, progress=False)
    no_tqdm(monkeypatch)
    capsys.readouterr()
    shown = run_sweep(spec, tmp_path / "shown", datasets=datasets, progress=True)
    err = capsys.readouterr().err
    assert shown.rows == quiet.rows
    for name, curves in quiet.histories.items():
        for metric, values in curves.items():
            np.testing.assert_array_equal(shown.histories[name][metric], values)
    # 4 batches per run; on one CPU device the 2 runs go one after the other
    steps = 8 if sweep_lib.run_mesh().size == 1 else 4
    assert re.search(rf"^epoch 1 \(2 runs\): {steps}/{steps} batch in \d+ s, 0 s left "
                     r"\[mazes/s=[\d.]+\]$", err, re.M), err
    again = run_sweep(spec, tmp_path / "again", datasets=datasets, progress=True)
    assert again.rows == quiet.rows
    group = quiet.rows[0]["group"]
    with open(tmp_path / "again" / "groups" / group / "result.json") as handle:
        assert json.load(handle)["compile_seconds"] == 0.0


# ----------------------------------------------------------------------------- 3D


@pytest.fixture(scope="module")
def doom_dataset():
    from jgppn.worlds.data import build_dataset

    return build_dataset(0, "news", 7, 32, 16, 8, progress=False)


def test_3d_epoch_and_streamed_epoch_with_progress_equal_without(doom_dataset, tmp_path):
    """The 3D training epoch (in memory: 4 batches of 8 report 1..4) and the streamed epoch
    (blocks of 16 mazes: the host reports 2 then 4 batches) give the same results with a
    sink as without."""
    config = tiny_config("vin", epochs=1)
    split = doom_dataset.train
    train = doom_split("news", synthetic_views(split.mazes, 16), split.mazes, split.goal_maps,
                       split.actions)
    hp = check_hparams(HP)
    state = doom_init_state(config, jax.random.key(0), hp, train)
    sink = Sink()
    plain = jit_train_epoch(config, state, hp, train)
    shown = jit_train_epoch(config, state, hp, train, on_batches=sink)
    jax.block_until_ready(shown)
    assert_trees_equal(plain, shown)
    assert sorted(sink.calls) == [1, 2, 3, 4]

    data_dir = write_synthetic_doom_dir(tmp_path / "data", doom_dataset, 16, shard_size=8)
    streamed_sink = Sink()
    plain = stream_epoch(config, state, hp, data_dir, 16)
    shown = stream_epoch(config, state, hp, data_dir, 16, streamed_sink)
    assert_trees_equal(plain, shown)
    assert streamed_sink.calls == [2, 4]


def test_3d_driver_with_progress_equals_quiet(doom_dataset, tmp_path, monkeypatch, capsys):
    """fit_doom with progress (tqdm missing) writes the quiet run's history; its batch bar
    ends at 4/4 batches."""
    data_dir = write_synthetic_doom_dir(tmp_path / "data", doom_dataset, 16, shard_size=16)
    config = tiny_config("vin", epochs=1)
    quiet = fit_doom(config, data_dir, 0, tmp_path / "quiet", HP, progress=False)
    no_tqdm(monkeypatch)
    capsys.readouterr()
    shown = fit_doom(config, data_dir, 0, tmp_path / "shown", HP, progress=True)
    err = capsys.readouterr().err
    assert _history(tmp_path / "quiet") == _history(tmp_path / "shown")
    assert quiet["test_opt"] == shown["test_opt"] and quiet["test_acc"] == shown["test_acc"]
    assert re.search(r"^epoch 1: 4/4 batch in \d+ s, 0 s left \[mazes/s=[\d.]+\]$", err,
                     re.M), err


# ----------------------------------------------------------------------------- the sink


class Clock:
    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now


def test_plain_bar_prints_batches_mazes_per_second_and_time_left(monkeypatch, capsys):
    """Without tqdm the sink's bar is a PlainBar: at most one line per 30 s, with the batches,
    the mazes/s so far and the time left at that rate (hand-computed, on a fake clock)."""
    no_tqdm(monkeypatch)
    clock = Clock()
    monkeypatch.setattr(progress_lib, "time", clock)
    sink = BatchProgress()
    sink.start(100, 3200, "epoch 3")  # 100 batches of 32 mazes: reports every 2 batches
    assert isinstance(sink._bar, PlainBar)
    clock.now = 10.0
    sink(np.int32(20))  # before the first 30 s: no line
    assert capsys.readouterr().err == ""
    clock.now = 40.0
    sink(np.array([30, 40]))  # batched counts: the largest; 40 batches in 40 s
    # 40 batches x 32 mazes / 40 s = 32 mazes/s; 60 batches left at 1 batch/s = 60 s
    assert capsys.readouterr().err == "epoch 3: 40/100 batch in 40 s, 1 min 00 s left " \
                                      "[mazes/s=32.0]\n"
    assert sink.position == 40
    sink(np.int32(38))  # an earlier count arriving late does not move the bar back
    assert sink.position == 40
    clock.now = 100.0
    sink(np.int32(100))
    assert capsys.readouterr().err == "epoch 3: 100/100 batch in 1 min 40 s, 0 s left " \
                                      "[mazes/s=32.0]\n"
    sink.close()  # the last line said it all: no second one
    assert capsys.readouterr().err == ""
    sink(np.int32(100))  # after close: ignored
    assert sink.position == 0 and capsys.readouterr().err == ""


def test_sink_counts_calls_of_blocks_and_devices():
    """A sweep layout (3 blocks of runs one after another on each of 2 devices, 4 batches
    per run): each pair of calls (one per device) moves the bar one report point, across
    blocks; mazes/s over all runs' mazes."""
    updates = []

    class Recorder:
        def __init__(self, total, **kwargs):
            self.total, self.kwargs, self.n = total, kwargs, 0

        def set_postfix(self, refresh=True, **values):
            self.postfix = values

        def update(self, n):
            self.n += n
            updates.append(self.n)

        def close(self):
            pass

    sink = BatchProgress(make_bar=Recorder)
    sink.start(4, 600, "epoch 1 (6 runs)", blocks=3, streams=2)
    assert sink._bar.total == 12 and sink._bar.kwargs["unit"] == "batch"
    for _ in range(3):
        for done in (1, 1, 2, 2, 3, 3, 4, 4):
            sink(done)
    assert updates == list(range(1, 13))
    with pytest.raises(ValueError, match="blocks must be an integer >= 1, got 0"):
        sink.start(4, 600, blocks=0)


def test_sink_is_hashable_and_stable():
    """Compiled epochs are cached by their sink: equal only to itself, hash stable while
    epochs start and end."""
    sink = BatchProgress()
    before = hash(sink)
    sink.start(4, 16, disable=True)
    sink(2)
    sink.close()
    assert hash(sink) == before and sink == sink and sink != BatchProgress()


def test_bench_train_progress_rows(capsys, monkeypatch):
    """``experiments.bench.bench_train --progress``: the row's epoch calls the sink (2 batches per
    epoch, a warm-up epoch and one timed) and is labelled so."""
    from experiments.bench import bench_train

    calls = []

    class Counting(BatchProgress):
        def __call__(self, done):
            calls.append(int(done))
            super().__call__(done)

    monkeypatch.setattr(bench_train, "BatchProgress", Counting)
    args = ["--models", "vin", "--batches", "2", "--batch-size", "4", "--eval-mazes", "4",
            "--repeats", "1", "--progress", "--k", "3", "--f", "3", "--l-h", "4"]
    assert bench_train.main(args) == 0
    out = capsys.readouterr().out
    rows = re.findall(r"^\| vin K=3 F=3 l_h=4 micro \d+ progress \|(.*)\|$", out,
                      re.MULTILINE)
    assert len(rows) == 2 and all(float(v) > 0 for v in rows[0].split("|"))
    assert calls == [1, 2, 1, 2]
