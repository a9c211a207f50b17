"""The paper's tables and figures in the order ``experiments.run_all`` runs them (shared runs
first): ``(results directory, module of experiments.paper)``; ``experiments.report`` lists
the finished ones in the same order."""

STEPS = (("2d-varying-k-f", "varying_k_f"), ("2d-varying-k", "varying_k"),
         ("2d-varying-f", "varying_f"), ("variance", "variance"),
         ("2d-learning-speed", "learning_speed"), ("2d-varying-maze-size", "maze_size"),
         ("2d-varying-train-size", "train_size"), ("sensitivity", "sensitivity"),
         ("stability", "stability"), ("lr", "lr"), ("hypervin", "hypervin"),
         ("size-generalisation", "size_generalisation"))
DOOM = "3d-results"  # the 3D table (experiments.paper.doom3d), run after the 2D ones
NAMES = tuple(name for name, _ in STEPS) + (DOOM,)
