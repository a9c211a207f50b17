"""The accelerator's float32 matmul precision forced on CPU: JAX's default precision there
is full float32, so an epoch under ``jax.default_matmul_precision("highest")`` (what the
device check's float32 rows use) gives the very same state and metrics."""

import jax
import numpy as np

from jgppn.models import PlannerConfig
from jgppn.train.training import (
    HParams,
    TrainConfig,
    check_hparams,
    jit_init_state,
    prepare_data,
    run_epoch,
)
from jgppn.worlds.data import build_dataset


def test_highest_precision_epoch_equals_the_default_on_cpu():
    data = prepare_data(build_dataset(0, "news", 7, 16, 8, 8, progress=False))
    config = TrainConfig(PlannerConfig(model="vin", k=2, f=3, l_h=4, l_q=4), batch_size=8)
    hp = check_hparams(HParams())
    state = jit_init_state(config, jax.random.key(0), hp, data.train)
    epoch = jax.jit(run_epoch, static_argnums=0)
    default = epoch(config, state, hp, data)
    assert "HIGHEST" not in epoch.lower(config, state, hp, data).as_text()
    with jax.default_matmul_precision("highest"):
        highest = epoch(config, state, hp, data)
        # the setting reaches the program: its matmuls are marked highest precision
        assert "precision = [HIGHEST, HIGHEST]" in epoch.lower(config, state, hp,
                                                               data).as_text()
    for a, b in zip(jax.tree.leaves(default), jax.tree.leaves(highest), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
