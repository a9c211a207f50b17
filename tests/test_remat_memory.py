"""remat=-1 bounds a deep training step's memory (XLA's memory analysis of the compiled
step, K = 1000), and a step too big for the machine is refused before it runs."""

from __future__ import annotations

import dataclasses

import jax
import pytest

from jgppn.models import PlannerConfig
from jgppn.models.config import resolve_impl
from jgppn.train import memory
from jgppn.train.memory import StepMemoryError, check_fits, step_memory
from jgppn.train.run import fit
from jgppn.train.training import TrainConfig

WIDTHS = {"vin": dict(l_h=8, l_q=8), "gppn": dict(l_h=8), "dtvin": dict(l_h=8, l_q=4)}


def deep(model: str, impl: str, remat: int, k: int = 1000) -> TrainConfig:
    planner = PlannerConfig(model=model, k=k, f=3, impl=impl, remat=remat, **WIDTHS[model])
    return TrainConfig(planner=planner, batch_size=2, micro_batch=2)


@pytest.mark.parametrize("impl", ["auto", "conv"])
@pytest.mark.parametrize("model", list(WIDTHS))
def test_sqrt_remat_bounds_the_deep_training_step(model, impl):
    """K = 1000 on 8x8 mazes: without remat the backward pass keeps every step's residuals,
    with remat=-1 (segments of 32 under a scan of 31) about 2·√K steps' worth; the training
    step (loss, gradients, RMSprop update) needs under a fifth of the memory."""
    if impl == "auto":
        assert resolve_impl(deep(model, impl, 0).planner) == "custom"  # the CPU default
    off = step_memory(deep(model, impl, 0), 8)
    on = step_memory(deep(model, impl, -1), 8)
    assert off is not None and on is not None, "this backend gives no memory analysis"
    assert on.temp < 0.2 * off.temp, (on, off)
    assert on.total < 0.25 * off.total, (on, off)


def test_sqrt_remat_memory_grows_as_sqrt_k():
    """VIN's default CPU form: K 250 -> 1000 multiplies the step's temporaries by about 4
    without remat and by about 2 (√4) with remat=-1."""
    grow = {}
    for remat in (0, -1):
        small, large = (step_memory(deep("vin", "auto", remat, k), 8).temp for k in (250, 1000))
        grow[remat] = large / small
    assert grow[0] > 3.0 and grow[-1] < 2.6, grow


def test_a_step_too_big_is_refused_with_the_estimate_and_advice():
    cfg = deep("vin", "auto", 0, k=50)
    compiled = jax.jit(lambda x: (x * 2).sum()).lower(jax.numpy.ones((256, 256))).compile()
    need = check_fits(compiled, available=1 << 40)
    assert need is not None and need.total >= 256 * 256 * 4
    with pytest.raises(StepMemoryError, match=r"needs about 0\.00 GiB .* but only 0\.00 GiB "
                                              r"is available; set remat=-1"):
        check_fits(compiled, remat=cfg.planner.remat, available=1000)
    with pytest.raises(StepMemoryError, match="lower micro_batch"):
        check_fits(compiled, remat=-1, available=1000)


def test_fit_refuses_before_the_first_step(dataset, tmp_path, monkeypatch):
    """The driver compiles the epoch, reads its memory and stops with the error; no epoch
    runs, no history row is written."""
    monkeypatch.setattr(memory, "available_bytes", lambda device=None: 4096)
    cfg = dataclasses.replace(deep("vin", "auto", 0, k=4), epochs=1, batch_size=16,
                              micro_batch=0, eval_batch_size=24)
    with pytest.raises(StepMemoryError, match=r"the training epoch needs about [0-9.]+ GiB "
                                              r".*0\.00 GiB is available; set remat=-1"):
        fit(cfg, dataset, 0, tmp_path / "run", progress=False)
    history = tmp_path / "run" / "history.jsonl"
    assert not history.exists() or history.read_text() == ""
