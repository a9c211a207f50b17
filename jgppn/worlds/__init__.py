"""The 2D maze worlds and exact answers about them.

``mechanisms`` (transition kernels: NEWS, Moore, differential drive), ``mazes`` (generation
as pure jit-compiled functions), ``planning`` (shortest distances, optimal actions, value
iteration), ``metrics`` (%Opt, %Suc and SPL of a policy), ``data`` (datasets: build, save,
load) and ``render_text`` (mazes and policies as text).

May import :mod:`jgppn.io` only (:mod:`jgppn.layers`).
"""
