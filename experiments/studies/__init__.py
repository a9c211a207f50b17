"""Studies beyond the paper's tables: planners on larger mazes than they were trained on
(``generalise``) and training on the authors' own generator's mazes (``authors_dataset``).

Imports :mod:`jgppn` and its own package only.
"""
