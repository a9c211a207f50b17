"""jgppn: Gated Path Planning Networks (Lee, Parisotto et al., ICML 2018) in JAX/Flax."""

from jgppn.mazes import generate_maze, generate_mazes, generate_mazes_and_goals
from jgppn.mechanisms import DIFFDRIVE, MOORE, NEWS, Mechanism, get_mechanism
from jgppn.metrics import (
    PolicyMetrics,
    actions_from_logits,
    policy_distances,
    policy_metrics,
)
from jgppn.planning import (
    optimal_action_mask,
    optimal_actions,
    optimal_distances,
    optimal_labels,
    unreachable_distance,
    value_iteration_actions,
)

__version__ = "0.1.0"

__all__ = [
    "DIFFDRIVE", "MOORE", "NEWS", "Mechanism", "PolicyMetrics", "actions_from_logits",
    "generate_maze", "generate_mazes", "generate_mazes_and_goals", "get_mechanism",
    "optimal_action_mask", "optimal_actions", "optimal_distances", "optimal_labels",
    "policy_distances", "policy_metrics", "unreachable_distance", "value_iteration_actions",
]
