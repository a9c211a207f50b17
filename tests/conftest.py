"""Fixtures shared by the training and sweep tests: one tiny 7x7 NEWS dataset.

The tests compile with ``--xla_backend_optimization_level=0`` by default. On the CPU, XLA's
LLVM optimisation of the suite's tiny programs costs more than they ever run (about half of
the suite's CPU time; measured in experiments/bench/PERFORMANCE.md). ``JGPPN_TEST_FAST_COMPILE=0``
compiles at XLA's default level instead, as users' programs do; ``JGPPN_TEST_FAST_COMPILE=2``
also turns LLVM's expensive passes off. The flags are appended to any ``XLA_FLAGS`` already
set (a level already named there is kept), before JAX starts its backend, and xdist's workers
and subprocesses started with this environment inherit them.

The LLVM flag is not in the default: with it and level 0 together for every program, XLA's
CPU compiler segfaulted in 2 of 3 whole-suite runs on 2 cores (one pytest worker each time,
in ``backend_compile_and_load``, during tests/test_training.py); level 0 alone ran the whole
suite without a crash every time it was tried. ``tests.test_models`` asks for level 0 on its
own programs too, so that it keeps it under ``JGPPN_TEST_FAST_COMPILE=0``.

Compiled programs are shared through JAX's persistent compilation cache, on by default. Many
tests build the same tiny programs again (each ``make_train`` or CLI subprocess traces fresh
closures, which JAX's in-memory caches do not recognise), and compiling is most of the suite's
time on a CPU. The cache is one new directory per session (fresh, like CI's clean clone; made
by the first process, inherited by xdist's workers and by subprocesses through the environment,
and removed at the end). It is keyed by the program, the compile options and the JAX version,
so a hit is the same executable. ``JGPPN_TEST_COMPILE_CACHE=0`` turns it off; a
``JAX_COMPILATION_CACHE_DIR`` already set is used as it is and kept.
"""

import atexit
import os
import shutil
import tempfile

OPTIMISATION_LEVEL_0 = "--xla_backend_optimization_level=0"
LLVM_CHEAP_PASSES = "--xla_llvm_disable_expensive_passes=true"


def _fast_compile_flags() -> None:
    setting = os.environ.get("JGPPN_TEST_FAST_COMPILE", "1")
    if setting not in ("0", "1", "2"):
        raise ValueError(f"JGPPN_TEST_FAST_COMPILE must be 0, 1 or 2, got {setting!r}")
    wanted = {"0": (), "1": (OPTIMISATION_LEVEL_0,),
              "2": (OPTIMISATION_LEVEL_0, LLVM_CHEAP_PASSES)}[setting]
    flags = os.environ.get("XLA_FLAGS", "")
    extra = [f for f in wanted if f.split("=")[0] not in flags]
    if extra:
        os.environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()


def _session_compile_cache() -> None:
    if os.environ.get("JGPPN_TEST_COMPILE_CACHE", "") == "0":
        return
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:  # the user's, or this pytest run's (a worker)
        return
    cache_dir = tempfile.mkdtemp(prefix="jgppn-test-xla-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = cache_dir
    # the suite's programs compile in well under JAX's default 1 s threshold
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    atexit.register(shutil.rmtree, cache_dir, ignore_errors=True)


_fast_compile_flags()  # before anything below imports JAX and starts its backend
_session_compile_cache()

import pytest  # noqa: E402

from jgppn.train.training import prepare_data  # noqa: E402
from jgppn.worlds.data import build_dataset  # noqa: E402


@pytest.fixture(scope="module")
def dataset():
    """64 / 24 / 24 mazes of 7x7 NEWS, seed 0."""
    return build_dataset(0, "news", 7, 64, 24, 24, batch_size=128, progress=False)


@pytest.fixture(scope="module")
def data(dataset):
    return prepare_data(dataset)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's in-memory caches of compiled programs after each test module: a worker
    runs hundreds of modules' programs, and keeping all of them grows its memory for the
    whole run (the persistent compilation cache on disk still serves a later recompile)."""
    yield
    import jax

    jax.clear_caches()
