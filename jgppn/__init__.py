"""jgppn: Gated Path Planning Networks (Lee, Parisotto et al., ICML 2018) in JAX/Flax."""

from jgppn.data import Dataset, Split, build_dataset, load_dataset, save_dataset
from jgppn.flops import matmul_flops
from jgppn.mazes import generate_maze, generate_mazes, generate_mazes_and_goals
from jgppn.mechanisms import DIFFDRIVE, MOORE, NEWS, Mechanism, get_mechanism
from jgppn.metrics import (
    PolicyMetrics,
    actions_from_logits,
    policy_distances,
    policy_metrics,
)
from jgppn.models import PlannerConfig, count_params, make_planner
from jgppn.planning import (
    optimal_action_mask,
    optimal_actions,
    optimal_distances,
    optimal_labels,
    unreachable_distance,
    value_iteration_actions,
)
from jgppn.run import fit
from jgppn.sweep import run_sweep, sweep_train
from jgppn.sweep_spec import SweepSpec
from jgppn.training import HParams, TrainConfig, make_train, prepare_data, train_run

__version__ = "0.1.0"

__all__ = [
    "Dataset", "HParams", "PlannerConfig", "Split", "SweepSpec", "TrainConfig",
    "build_dataset", "count_params", "fit", "load_dataset", "make_planner", "make_train",
    "matmul_flops",
    "prepare_data", "run_sweep", "save_dataset", "sweep_train", "train_run",
    "DIFFDRIVE", "MOORE", "NEWS", "Mechanism", "PolicyMetrics", "actions_from_logits",
    "generate_maze", "generate_mazes", "generate_mazes_and_goals", "get_mechanism",
    "optimal_action_mask", "optimal_actions", "optimal_distances", "optimal_labels",
    "policy_distances", "policy_metrics", "unreachable_distance", "value_iteration_actions",
]
