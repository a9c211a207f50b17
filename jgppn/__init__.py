"""jgppn: Gated Path Planning Networks (Lee, Parisotto et al., ICML 2018) in JAX/Flax.

The public names below are imported on first use (PEP 562), so that ``import jgppn`` or a
low layer such as ``jgppn.mazes`` does not pull in the training loop, orbax or matplotlib.
"""

from __future__ import annotations

import importlib
import importlib.util

__version__ = "0.1.0"

_EXPORTS = {
    "jgppn.data": ("Dataset", "Split", "build_dataset", "load_dataset", "save_dataset"),
    "jgppn.flops": ("matmul_flops",),
    "jgppn.mazes": ("generate_maze", "generate_mazes", "generate_mazes_and_goals"),
    "jgppn.mechanisms": ("DIFFDRIVE", "MOORE", "NEWS", "Mechanism", "get_mechanism"),
    "jgppn.metrics": ("PolicyMetrics", "actions_from_logits", "policy_distances",
                      "policy_metrics"),
    "jgppn.models": ("PlannerConfig", "count_params", "make_planner"),
    "jgppn.planning": ("optimal_action_mask", "optimal_actions", "optimal_distances",
                       "optimal_labels", "unreachable_distance", "value_iteration_actions"),
    "jgppn.pretrained_models": ("pretrained", "pretrained_info", "pretrained_names"),
    "jgppn.run": ("fit",),
    "jgppn.sweep": ("run_sweep", "sweep_train"),
    "jgppn.sweep_spec": ("SweepSpec",),
    "jgppn.training": ("HParams", "TrainConfig", "make_train", "prepare_data", "train_run"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        if importlib.util.find_spec(f"jgppn.{name}") is None:
            raise AttributeError(f"module 'jgppn' has no attribute {name!r}")
        return importlib.import_module(f"jgppn.{name}")  # a submodule, as jgppn.training
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
