"""jgppn.io.checkpoint: a model that does not match a stored step is refused from the step's
metadata, with the arrays that differ named, before any array is read."""

import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.io import checkpoint
from jgppn.io.checkpoint import CheckpointError

STORED = {"w": jnp.arange(6.0).reshape(2, 3), "opt": (jnp.zeros(3, jnp.int32),)}


@pytest.fixture()
def mgr(tmp_path):
    mgr = checkpoint.manager(tmp_path / "ckpt")
    checkpoint.save(mgr, 7, STORED)
    yield mgr
    mgr.close()


def test_a_matching_template_restores_the_stored_values(mgr):
    template = {"w": jnp.zeros((2, 3)), "opt": (jnp.ones(3, jnp.int32),)}
    restored = checkpoint.restore(mgr, template)
    assert np.array_equal(restored["w"], STORED["w"])
    assert np.array_equal(restored["opt"][0], STORED["opt"][0])
    assert checkpoint.latest_step(mgr) == 7


@pytest.mark.parametrize("template, message", [
    ({"w": jnp.zeros((3, 3)), "opt": (jnp.zeros(3, jnp.int32),)},
     r"\(w: stored \(2, 3\) float32, model \(3, 3\) float32\)"),
    ({"w": jnp.zeros((2, 3)), "opt": (jnp.zeros(3, jnp.float32),)},
     r"\(opt.0: stored \(3,\) int32, model \(3,\) float32\)"),
    ({"w": jnp.zeros((2, 3))}, r"\(not in the model: \['opt.0'\]\)"),
    ({"w": jnp.zeros((2, 3)), "opt": (jnp.zeros(3, jnp.int32),), "b": jnp.zeros(1)},
     r"\(not in the checkpoint: \['b'\]\)"),
])
def test_a_mismatch_names_the_arrays_that_differ(mgr, template, message):
    with pytest.raises(CheckpointError, match=r"checkpoint 7 cannot be restored into this "
                       r"model " + message):
        checkpoint.restore(mgr, template)


def test_no_step_is_one_clear_error(tmp_path):
    empty = checkpoint.manager(tmp_path / "empty")
    with pytest.raises(CheckpointError, match="no checkpoint to restore"):
        checkpoint.restore(empty, STORED)
    empty.close()
