"""jgppn: Gated Path Planning Networks (Lee, Parisotto et al., ICML 2018) in JAX/Flax.

The public names below are imported on first use (PEP 562), so that ``import jgppn`` or a
low layer such as ``jgppn.worlds.mazes`` does not pull in the training loop, orbax or
matplotlib.

The subpackages are layers, bottom first (:mod:`jgppn.layers`): ``io``, ``worlds``,
``models``, ``train``, then ``doom``, ``sweeps`` and ``weights``, then ``analysis`` and
``cli``. The flat module paths of earlier releases (``jgppn.training``, ``jgppn.mazes``,
``jgppn.data``, ...) stay importable: :data:`MODULE_ALIASES` maps each to its module, which
an import of the old path returns itself (one module object, whichever path imported it);
``python -m jgppn.data`` runs it too.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys

__version__ = "0.1.0"

_EXPORTS = {
    "jgppn.analysis.flops": ("matmul_flops",),
    "jgppn.models": ("PlannerConfig", "count_params", "make_planner"),
    "jgppn.sweeps.sweep": ("run_sweep", "sweep_train"),
    "jgppn.sweeps.sweep_spec": ("SweepSpec",),
    "jgppn.train.run": ("fit",),
    "jgppn.train.training": ("HParams", "TrainConfig", "make_train", "prepare_data", "train_run"),
    "jgppn.weights.pretrained_models": ("pretrained", "pretrained_info", "pretrained_names"),
    "jgppn.worlds.data": ("Dataset", "Split", "build_dataset", "load_dataset", "save_dataset"),
    "jgppn.worlds.mazes": ("generate_maze", "generate_mazes", "generate_mazes_and_goals"),
    "jgppn.worlds.mechanisms": ("DIFFDRIVE", "MOORE", "NEWS", "Mechanism", "get_mechanism"),
    "jgppn.worlds.metrics": ("PolicyMetrics", "actions_from_logits", "policy_distances",
                             "policy_metrics"),
    "jgppn.worlds.planning": ("optimal_action_mask", "optimal_actions", "optimal_distances",
                              "optimal_labels", "unreachable_distance",
                              "value_iteration_actions"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)

# The flat module paths of earlier releases, by the subpackage each module now lives in.
_FLAT_PATHS = {
    "io": ("checkpoint", "configio", "fileio", "progress"),
    "worlds": ("data", "mazes", "mechanisms", "metrics", "planning", "render_text"),
    "train": ("engine", "micro_batches", "run", "training"),
    "sweeps": ("sweep", "sweep_flat", "sweep_programs", "sweep_spec", "sweep_summary",
               "sweep_values"),
    "weights": ("pretrained_models", "torch_checkpoint"),
    "analysis": ("diagnostics", "evaluate", "flops", "notebook", "plot", "reproduce",
                 "reproduce_tables"),
    "cli": ("commands",),  # jgppn.cli is the package now; it gives the old module's names
}
MODULE_ALIASES = {f"jgppn.{name}": f"jgppn.{package}.{name}"
                  for package, names in _FLAT_PATHS.items() for name in names}
MODULE_ALIASES["jgppn.pretrained_data"] = "jgppn.weights.data"


class _AliasLoader(importlib.abc.Loader):
    """Loads an old module path as the module it names now (the same object)."""

    def __init__(self, target: str):
        self.target = target

    def create_module(self, spec):
        module = importlib.import_module(self.target)
        self.spec = module.__spec__
        return module

    def exec_module(self, module):
        # The import system set ``__spec__`` to the alias's spec; the module keeps its own.
        module.__spec__ = self.spec

    def get_code(self, fullname):  # ``python -m jgppn.<old>`` (runpy) runs the module's code
        return importlib.util.find_spec(self.target).loader.get_code(self.target)


class _AliasFinder(importlib.abc.MetaPathFinder):
    """Finds the old module paths of :data:`MODULE_ALIASES`."""

    def find_spec(self, fullname, path=None, target=None):
        new = MODULE_ALIASES.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(new))


if not any(isinstance(finder, _AliasFinder) for finder in sys.meta_path):
    sys.meta_path.append(_AliasFinder())


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        if importlib.util.find_spec(f"jgppn.{name}") is None:
            raise AttributeError(f"module 'jgppn' has no attribute {name!r}")
        return importlib.import_module(f"jgppn.{name}")  # a submodule, as jgppn.train
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
