"""Fixtures shared by the training and sweep tests: one tiny 7x7 NEWS dataset.

The suite's programs are tiny and compiled once each: on the CPU, LLVM's optimisation of
them costs more than they ever run (about half of a test's CPU time at the default level).
So the tests compile with ``--xla_backend_optimization_level=0`` and LLVM's expensive passes
off (``tests.test_models`` already asked for the first per program), appended to any
``XLA_FLAGS`` already set, before JAX starts its backend; xdist's workers and subprocesses
started with this environment inherit them. ``JGPPN_TEST_XLA_OPTIMISE=1`` keeps XLA's default
optimisation (to run a test as the library runs)."""

import os

FAST_COMPILE_FLAGS = ("--xla_backend_optimization_level=0",
                      "--xla_llvm_disable_expensive_passes=true")


def _fast_compile_flags() -> None:
    if os.environ.get("JGPPN_TEST_XLA_OPTIMISE", "") not in ("", "0"):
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
