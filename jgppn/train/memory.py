"""Memory of a training step, from XLA's analysis of the compiled program, and the check that
refuses a program too big for the machine before it runs.

:func:`step_memory` compiles one optimizer step of a :class:`TrainConfig` on abstract inputs
(no data, no device memory) and reads ``Compiled.memory_analysis()``: the bytes of the
step's arguments, outputs and temporaries. :func:`check_fits` compares a compiled program's
bytes with the memory the device has free (:func:`available_bytes`) and raises
:class:`StepMemoryError` with both figures and what to change, instead of an out-of-memory
crash part-way through.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp

GIB = 2 ** 30


class StepMemoryError(MemoryError):
    """A compiled training program needs more memory than the device has available."""


class StepMemory(NamedTuple):
    """Bytes of a compiled program (XLA's memory analysis)."""

    temp: int  # temporaries: activations, saved residuals, workspace
    arguments: int
    outputs: int
    aliased: int  # outputs written in place of arguments (counted once)

    @property
    def total(self) -> int:
        """Bytes resident while the program runs: arguments + outputs − aliased + temp."""
        return self.arguments + self.outputs - self.aliased + self.temp


def compiled_memory(compiled) -> StepMemory | None:
    """:class:`StepMemory` of a ``jax.stages.Compiled``; None where the backend gives none."""
    stats = compiled.memory_analysis()
    if stats is None:
        return None
    return StepMemory(int(stats.temp_size_in_bytes), int(stats.argument_size_in_bytes),
                      int(stats.output_size_in_bytes), int(stats.alias_size_in_bytes))


def available_bytes(device=None) -> int | None:
    """Bytes free for a program on ``device`` (default: the first device): on an accelerator
    its allocator's limit less what is in use, on the CPU the host's ``MemAvailable``
    (/proc/meminfo); None when neither is known."""
    device = jax.devices()[0] if device is None else device
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
        return None
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def check_fits(compiled, what: str = "the training step", remat: int | None = None,
               available: int | None = None) -> StepMemory | None:
    """The compiled program's :class:`StepMemory`, or :class:`StepMemoryError` if its total
    exceeds ``available`` bytes (None: :func:`available_bytes`). ``remat``: the planner's
    setting, to say what to change. Nothing is checked where either figure is unknown."""
    need = compiled_memory(compiled)
    free = available_bytes() if available is None else available
    if need is None or free is None or need.total <= free:
        return need
    advice = ("set remat=-1 (--remat -1: checkpoint the recurrence every round(sqrt(K)) "
              "steps)" if remat == 0 else "lower micro_batch, the batch size, K or the maze size")
    raise StepMemoryError(
        f"{what} needs about {need.total / GIB:.2f} GiB (XLA's memory analysis of the "
        f"compiled program; {need.temp / GIB:.2f} GiB of it temporaries) but only "
        f"{free / GIB:.2f} GiB is available; {advice}")


def training_step(config):
    """``(step, abstract_args)`` of one optimizer step of ``config`` (a 2D
    :class:`~jgppn.train.settings.TrainConfig`): ``step(params, opt_state, hparams, split,
    order) -> (params, opt_state, metrics)`` (:func:`jgppn.train.engine.train_steps` over one
    batch) and ``abstract_args(maze_size)``, its arguments as ShapeDtypeStructs for batches
    of ``config.batch_size`` mazes."""
    from jgppn.train import engine
    from jgppn.train.training import PlannerTask, SplitArrays

    task = PlannerTask(config)
    b, o = config.batch_size, config.planner.num_orientations

    def step(params, opt_state, hparams, split, order):
        return engine.train_steps(task, params, opt_state, hparams, split, order)

    def abstract_args(maze_size: int):
        grid = jax.ShapeDtypeStruct((b, o, maze_size, maze_size), jnp.uint8)
        split = SplitArrays(jax.ShapeDtypeStruct((b, maze_size, maze_size), jnp.uint8), grid,
                            grid, jax.ShapeDtypeStruct(grid.shape, jnp.int32))
        hparams = engine.as_float32(engine.HParams())
        params = jax.eval_shape(task.init_params, jax.random.key(0), split)
        opt_state = jax.eval_shape(engine.make_optimizer(config, hparams).init, params)
        return params, opt_state, hparams, split, jax.ShapeDtypeStruct((1, b), jnp.int32)

    return step, abstract_args


def step_memory(config, maze_size: int) -> StepMemory | None:
    """:class:`StepMemory` of one optimizer step of ``config`` (a 2D
    :class:`~jgppn.train.settings.TrainConfig`) on batches of ``config.batch_size`` mazes
    of ``maze_size``, compiled for the default backend on abstract inputs: the loss and
    gradients of the whole batch (as micro-batches when ``config.micro_batch`` or the
    automatic choice asks) and the optimizer update (:func:`training_step`)."""
    step, abstract_args = training_step(config)
    return compiled_memory(jax.jit(step).lower(*abstract_args(maze_size)).compile())
