"""Imports are safe under transforms: no module builds a JAX array when it is imported, and
the package's first use can happen inside ``jax.jit`` or ``jax.vmap``, traced twice with
different shapes (a JAX array built at import inside a trace would be a tracer, and leak into
the second trace)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# Calls that build (or transform) arrays; at import time none may run.
ARRAY_CALLS = ("jnp.", "jax.numpy.", "jax.random.", "jax.lax.", "lax.", "jax.nn.",
               "jax.device_put", "jax.vmap", "jax.eval_shape", "jax.make_array")


def import_time_calls(source: str) -> list[str]:
    """Array-building calls that run when ``source`` is imported: at module level, in class
    bodies, in default argument values and in decorators (function bodies run later)."""
    found = []

    def scan(node):
        for child in ast.walk(node):
            if isinstance(child, ast.Call) and ast.unparse(child.func).startswith(ARRAY_CALLS):
                found.append(f"{child.lineno}: {ast.unparse(child)[:60]}")

    def visit(body):
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for expr in [*node.decorator_list, *node.args.defaults,
                             *[d for d in node.args.kw_defaults if d is not None]]:
                    scan(expr)
            elif isinstance(node, ast.ClassDef):
                for expr in [*node.decorator_list, *node.bases]:
                    scan(expr)
                visit(node.body)
            elif isinstance(node, (ast.If, ast.Try, ast.With)):
                visit([n for n in ast.iter_child_nodes(node) if isinstance(n, ast.stmt)])
            else:
                scan(node)

    visit(ast.parse(source).body)
    return found


def test_the_scan_sees_import_time_arrays():
    source = ("import jax.numpy as jnp\nA = jnp.array([1])\n"
              "class C:\n    B = jnp.zeros(2)\n    def f(self, x=jnp.ones(1)):\n"
              "        return jnp.zeros(3)\n"
              "def g():\n    return jnp.arange(4)\n"
              "try:\n    D = jax.random.key(0)\nexcept ImportError:\n    pass\n")
    assert import_time_calls(source) == ["2: jnp.array([1])", "4: jnp.zeros(2)",
                                         "5: jnp.ones(1)", "10: jax.random.key(0)"]


def test_no_module_builds_a_jax_array_at_import():
    found = {str(path.relative_to(ROOT)): calls
             for path in sorted((ROOT / "jgppn").rglob("*.py"))
             if (calls := import_time_calls(path.read_text()))}
    assert found == {}


@pytest.mark.parametrize("mode", ["jit", "vmap"])
def test_first_use_inside_a_transform_traced_twice(mode):
    """A fresh interpreter (tests/first_use_worker.py) whose first use of maze generation,
    the exact planner, a planner's init/apply and a training run happens inside the
    transform; the larger trace is checked against the same functions outside it."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT),
           # the programs are tiny and only traced for this test: compile them fast
           "XLA_FLAGS": "--xla_backend_optimization_level=0 "
                        "--xla_llvm_disable_expensive_passes=true"}
    out = subprocess.run([sys.executable, str(ROOT / "tests" / "first_use_worker.py"), mode],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == ["ok", "mazes", "ok", "planning", "ok", "planner", "ok",
                                  "training"]
