"""PlannerConfig: the hyperparameters of a planner, validated on construction."""

from __future__ import annotations

from dataclasses import dataclass

from jgppn.models.remat import check_remat
from jgppn.worlds.mechanisms import get_mechanism

MODELS = ("vin", "gppn", "hypervin", "dtvin", "convgppn", "symvin", "symgppn")
# The planners built from group convolutions (PlannerConfig.group, equivariant_head):
SYMMETRIC_MODELS = ("symvin", "symgppn")
GROUPS = ("d4", "c4")
GATES = ("single", "full")
DTYPES = ("float32", "bfloat16")
# How the planners compute (same maths, same parameters; speed and memory only):
IMPLS = ("auto", "custom", "conv", "autodiff", "reference")
# The form "auto" becomes on each backend; any backend not named here gets AUTO_IMPL_DEFAULT.
AUTO_IMPL = {"cpu": "custom"}
AUTO_IMPL_DEFAULT = "conv"


@dataclass(frozen=True)
class PlannerConfig:
    """Hyperparameters of a VIN / GPPN / Hyper-VIN planner.

    - ``k``: iterations. Every model computes exactly K recurrent maps: VIN/Hyper-VIN the value
      maps v¹..v^K (K+1 q-convolutions, the last one feeds the policy), GPPN the hidden maps
      h¹..h^K (h¹ = h0 from the conv stem, then K−1 LSTM updates), as in the original code.
    - ``f``: odd kernel size of the recurrent convolution (VIN q-conv, GPPN h→x conv).
    - ``l_h``: hidden channels (VIN/Hyper-VIN stem, GPPN LSTM state; also the Hyper-VIN
      hypernetwork width). ``l_q``: q-channels per orientation (VIN, Hyper-VIN). Hyper-VIN keeps
      a predicted ``F·F·2O × l_q·O`` kernel per cell, so use a small ``l_q`` for it (the paper's
      Hyper-VIN table halved the hidden sizes: l_h=75, l_q=300, F=3).
    - ``model`` "dtvin": DT-VIN (:mod:`jgppn.models.dtvin`), VIN with a transition kernel per
      cell predicted from the maze; ``l_q`` is its latent actions per orientation (it keeps an
      ``l_q·O × F·F·O`` kernel per cell: use a small ``l_q``) and ``hyper_kernel`` the
      receptive field of the conv that predicts the kernel.
    - ``model`` "convgppn", "symvin", "symgppn": SymPlan's planners (:mod:`jgppn.models.symplan`):
      a ConvLSTM fed the reward map at every step, and VIN and that ConvLSTM built from group
      convolutions. ``l_h`` is their stem width, ``l_q`` their recurrent features (fields: a
      regular field has |G| channels, so SymVIN/SymGPPN are |G| times wider than the same
      l_q in VIN); SymPlan's settings are l_h 150, l_q 40 (``experiments.studies.symplan``).
    - ``group``: the symmetry of SymVIN/SymGPPN, "d4" (quarter-turns and mirrors, order 8) or
      "c4" (quarter-turns, order 4); other planners ignore it.
    - ``equivariant_head``: SymVIN/SymGPPN's readout; False (SymPlan's default) a plain 1×1
      conv, True an exactly equivariant one (:func:`jgppn.models.groups.action_pooling`);
      other planners ignore it, as they ignore ``group`` (so that a sweep over models can set
      both in its base).
      Symmetric planners need a position-only mechanism (news, moore): differential drive's
      heading is not a field the grid's symmetries act on.
    - ``hyper_kernel``: odd receptive field of the Hyper-VIN hypernetwork's first convolution
      over the maze and goal map (default 3: each cell's predicted kernel sees its 3×3
      neighbourhood; 1: only its own cell). The paper's appendix does not say which it used;
      other models ignore it.
    - ``gppn_gate``: "single" (the paper's experiments: a one-channel F×F conv of h feeds a
      per-cell LSTMCell) or "full" (a ConvLSTM: all 4 gates from an F×F conv of h).
    - ``dtype``: compute dtype; parameters stay float32 and logits are returned as float32.
    - ``unroll``: ``lax.scan`` unroll factor of the K-step recurrence (speed only).
    - ``remat``: rematerialise the recurrence in the backward pass (memory only; same logits
      and gradients): 0 off, n ≥ 1 checkpoint every n recurrent steps, -1 every round(√K)
      steps (see :mod:`jgppn.models.remat` and each model's docstring).
    - ``impl``: how the recurrence is computed; the same maths and the same parameters, so
      logits and gradients agree to float32 rounding (speed and memory only):

      - "custom": F×F convolutions as patch matmuls (GPPN's single gate: one fused matmul of h
        with ``[w_hh | taps of conv_x]``, then a shifted sum), hand-written backward passes
        for GPPN's single gate, VIN and Hyper-VIN. The fast form on CPU, where XLA runs a
        convolution's kernel gradient inside a loop as a naive convolution.
      - "conv": the recurrent convolutions by ``lax.conv_general_dilated`` (cuDNN on GPU,
        the MXU's native op on TPU), differentiated by JAX.
      - "autodiff": the "custom" forward, differentiated by JAX (a check of the hand-written
        backward passes).
      - "reference": the plain modules of :mod:`jgppn.models.reference` (``lax.conv``
        everywhere, the textbook LSTM cell), for checking the others; slow.
      - "auto" (default): chosen per backend when the model is traced (:func:`resolve_impl`):
        "custom" on CPU, "conv" on GPU and TPU. "conv" there is a judgement, not a
        measurement: the recurrent convs are convolutions that cuDNN/XLA:TPU run natively,
        and "custom"'s fused matmul and hand-written backward were tuned against XLA:CPU
        only; the device benchmark (``experiments/bench/bench_models.py``) times both.

      Hyper-VIN's per-cell kernels are not a convolution: "custom" is its hand-written
      backward pass, "conv" and "autodiff" the same forward differentiated by JAX.
    """

    model: str = "gppn"
    mechanism: str = "news"
    k: int = 20
    f: int = 9
    l_h: int = 150
    l_q: int = 600
    gppn_gate: str = "single"
    dtype: str = "float32"
    unroll: int = 1
    remat: int = 0
    impl: str = "auto"
    hyper_kernel: int = 3
    group: str = "d4"
    equivariant_head: bool = False

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"unknown model {self.model!r}; expected one of {MODELS}")
        try:
            get_mechanism(self.mechanism)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"unknown mechanism {self.mechanism!r}") from err
        for name in ("k", "f", "l_h", "l_q", "unroll", "hyper_kernel"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        check_remat(self.remat)
        if self.f % 2 == 0:
            raise ValueError(f"f must be odd (zero 'same' padding), got f={self.f}")
        if self.hyper_kernel % 2 == 0:
            raise ValueError(f"hyper_kernel must be odd (zero 'same' padding), got "
                             f"hyper_kernel={self.hyper_kernel}")
        if self.gppn_gate not in GATES:
            raise ValueError(f"unknown gppn_gate {self.gppn_gate!r}; expected one of {GATES}")
        if self.dtype not in DTYPES:
            raise ValueError(f"unknown dtype {self.dtype!r}; expected one of {DTYPES}")
        if self.impl not in IMPLS:
            raise ValueError(f"unknown impl {self.impl!r}; expected one of {IMPLS}")
        if self.group not in GROUPS:
            raise ValueError(f"unknown group {self.group!r}; expected one of {GROUPS}")
        if not isinstance(self.equivariant_head, bool):
            raise ValueError(f"equivariant_head must be True or False, got "
                             f"{self.equivariant_head!r}")
        if self.model in SYMMETRIC_MODELS and self.num_orientations != 1:
            mirror = " (mirroring is not a symmetry of it)" if self.group == "d4" else ""
            raise ValueError(f"model {self.model!r} (group {self.group!r}) cannot plan with "
                             f"mechanism {self.mechanism!r}{mirror}: its goal map has a heading "
                             f"per orientation, which the grid's rotations and mirrorings do "
                             f"not act on as fields; use 'news' or 'moore', or model "
                             f"'convgppn'")

    @property
    def cell_width(self) -> int:
        """Floats per grid cell of the planner's widest per-step activation (a memory-footprint
        estimate: GPPN's fused [gates | taps] projection or the ConvLSTM's F·F·l_h patches, VIN's
        q-map, Hyper-VIN's per-cell kernel)."""
        o = self.num_orientations
        if self.model == "gppn":
            return (4 * self.l_h + self.f ** 2 if self.gppn_gate == "single"
                    else self.f ** 2 * self.l_h)
        if self.model == "vin":
            return max(self.l_h, self.l_q * o)
        if self.model in ("convgppn", "symgppn"):  # the gate conv's F·F patches of [R, h]
            return self.f ** 2 * (o + self.l_q) * self.group_order + 4 * self.l_q * self.group_order
        if self.model == "symvin":
            return max(self.l_h, self.l_q * self.group_order)
        if self.model == "dtvin":  # the per-cell transition kernel T
            return max(self.l_h, self.l_q * o * self.f ** 2 * o)
        return self.f ** 2 * 2 * o * self.l_q * o

    @property
    def group_order(self) -> int:
        """|G|, channels per regular field of the planner (1 for non-symmetric planners)."""
        if self.model not in SYMMETRIC_MODELS:
            return 1
        return {"c4": 4, "d4": 8}[self.group]

    @property
    def num_actions(self) -> int:
        """A, the mechanism's number of actions."""
        return get_mechanism(self.mechanism).num_actions

    @property
    def num_orientations(self) -> int:
        """O, the mechanism's number of orientations."""
        return get_mechanism(self.mechanism).num_orientations


def impl_for_backend(impl: str, backend: str | None = None) -> str:
    """The concrete form ("custom", "conv", "autodiff" or "reference") that ``impl`` names on
    ``backend`` ("cpu", "gpu", "tpu", ...; None: ``jax.default_backend()``, i.e. where the
    model is being traced). Only "auto" depends on the backend (see :data:`AUTO_IMPL`)."""
    if impl not in IMPLS:
        raise ValueError(f"unknown impl {impl!r}; expected one of {IMPLS}")
    if impl != "auto":
        return impl
    if backend is None:
        import jax  # here, so that building and checking configs never touches JAX

        backend = jax.default_backend()
    return AUTO_IMPL.get(backend, AUTO_IMPL_DEFAULT)


def resolve_impl(config: PlannerConfig, backend: str | None = None) -> str:
    """The form ``config.impl`` runs as on ``backend`` (None: the default backend), e.g.
    ``resolve_impl(PlannerConfig(), "gpu") == "conv"``; pass the result as ``impl`` to run a
    backend's choice elsewhere (``dataclasses.replace(config, impl=resolve_impl(config,
    "gpu"))`` on CPU)."""
    return impl_for_backend(config.impl, backend)


def module_impl(impl: str, backend: str | None = None) -> str:
    """:func:`impl_for_backend` for the optimised modules (GPPN, VIN, Hyper-VIN), which run
    "custom", "conv" and "autodiff"; "reference" is the separate modules of
    :mod:`jgppn.models.reference`, which ``make_planner`` builds."""
    impl = impl_for_backend(impl, backend)
    if impl == "reference":
        raise ValueError("impl 'reference' is the modules of jgppn.models.reference; build them "
                         "with make_planner(PlannerConfig(impl='reference'))")
    return impl
