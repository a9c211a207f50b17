"""Looking at trained planners and reporting them: ``evaluate`` (a saved run on any dataset),
``diagnostics`` (where a planner goes wrong), ``flops`` (matmul FLOPs from a jaxpr),
``plot`` (matplotlib pictures), ``notebook`` (helpers of ``notebooks/``), ``reproduce`` and
``reproduce_tables`` (the paper's tables and figures, next to ``paper_tables.json``).

May import every layer below it, not :mod:`jgppn.cli` (:mod:`jgppn.layers`).
"""
