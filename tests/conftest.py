"""Fixtures shared by the training and sweep tests: one tiny 7x7 NEWS dataset.

Fast compiles are opt-in. ``JGPPN_TEST_FAST_COMPILE=1`` compiles the tests with
``--xla_backend_optimization_level=0`` and LLVM's expensive passes off. On the CPU, LLVM's
optimisation of the suite's tiny programs costs more than they ever run. The flags are
appended to any ``XLA_FLAGS`` already set, before JAX starts its backend, and xdist's workers
and subprocesses started with this environment inherit them.

They are not the default: with both flags set for every program, XLA's CPU compiler
segfaulted in 2 of 3 whole-suite runs on 2 cores (one pytest worker each time, in
``backend_compile_and_load``, during tests/test_training.py), and no run crashed without
them. ``tests.test_models`` still asks for level 0 on its own programs, as it did before.
"""

import os

FAST_COMPILE_FLAGS = ("--xla_backend_optimization_level=0",
                      "--xla_llvm_disable_expensive_passes=true")


def _fast_compile_flags() -> None:
    if os.environ.get("JGPPN_TEST_FAST_COMPILE", "") in ("", "0"):
        return
    flags = os.environ.get("XLA_FLAGS", "")
    extra = [f for f in FAST_COMPILE_FLAGS if f.split("=")[0] not in flags]
    if extra:
        os.environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()


_fast_compile_flags()  # before anything below imports JAX and starts its backend

import pytest  # noqa: E402

from jgppn.data import build_dataset  # noqa: E402
from jgppn.training import prepare_data  # noqa: E402


@pytest.fixture(scope="module")
def dataset():
    """64 / 24 / 24 mazes of 7x7 NEWS, seed 0."""
    return build_dataset(0, "news", 7, 64, 24, 24, batch_size=128, progress=False)


@pytest.fixture(scope="module")
def data(dataset):
    return prepare_data(dataset)
