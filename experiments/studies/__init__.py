"""Studies beyond the paper's tables: planners on larger mazes than they were trained on
(``generalise``), training on the authors' own generator's mazes (``authors_dataset``),
SymPlan's table (``symplan``) and long horizons with DT-VIN (``long_horizon``, its datasets
``long_horizon_data``); the last two are staged (``staged_cli``: advanced to an epoch budget
and resumed).

Imports :mod:`jgppn` and its own package only.
"""
