"""Planners: VIN, GPPN and Hyper-VIN as Flax Linen modules, built from a PlannerConfig.

Every planner maps ``apply({'params': p}, mazes [B,S,S], goal_maps [B,O,S,S])`` to float32
logits ``[B,A,O,S,S]`` (axis 1 action, axis 2 orientation), for any maze size S.

Modules: :mod:`~jgppn.models.gppn`, :mod:`~jgppn.models.vin` and :mod:`~jgppn.models.hypervin`
are the models (their equations first); :mod:`~jgppn.models.gppn_fused` and
:mod:`~jgppn.models.vin_sparse` the fast forms of GPPN's and VIN's recurrences;
:mod:`~jgppn.models.reference` the same planners written plainly; :mod:`~jgppn.models.common`
the shared pieces (convolutions, initialisers, the fields every planner declares).

May import :mod:`jgppn.worlds` and :mod:`jgppn.io` (:mod:`jgppn.layers`).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import numpy as np

from jgppn.models.common import compute_dtype
from jgppn.models.config import PlannerConfig, resolve_impl
from jgppn.models.dtvin import DTVIN
from jgppn.models.gppn import GPPN
from jgppn.models.hypervin import HyperVIN
from jgppn.models.reference import ReferenceGPPN, ReferenceHyperVIN, ReferenceVIN
from jgppn.models.reference_dtvin import ReferenceDTVIN
from jgppn.models.reference_symplan import ReferenceConvGPPN, ReferenceSymGPPN, ReferenceSymVIN
from jgppn.models.symplan import ConvGPPN, SymGPPN, SymVIN
from jgppn.models.vin import VIN


def make_planner(config: PlannerConfig) -> nn.Module:
    """The Flax module that ``config`` describes.

    ``config.impl`` "reference" builds the plain modules of :mod:`jgppn.models.reference`
    (same parameters; they ignore ``unroll`` and ``remat``, speed and memory only); any
    other value is passed to the optimised module, which resolves "auto" for the backend it
    is traced on (:func:`resolve_impl`).
    """
    if config.model in SYMPLAN_MODELS:
        return _symplan_planner(config)
    if config.impl == "reference":
        plain = dict(num_actions=config.num_actions, num_orientations=config.num_orientations,
                     k=config.k, f=config.f, l_h=config.l_h, dtype=compute_dtype(config.dtype))
        if config.model == "vin":
            return ReferenceVIN(l_q=config.l_q, **plain)
        if config.model == "hypervin":
            return ReferenceHyperVIN(l_q=config.l_q, hyper_kernel=config.hyper_kernel, **plain)
        if config.model == "dtvin":
            return ReferenceDTVIN(l_q=config.l_q, hyper_kernel=config.hyper_kernel, **plain)
        return ReferenceGPPN(gate=config.gppn_gate, **plain)
    common = dict(num_actions=config.num_actions, num_orientations=config.num_orientations,
                  k=config.k, f=config.f, l_h=config.l_h, dtype=compute_dtype(config.dtype),
                  unroll=config.unroll, remat=config.remat)
    if config.model == "vin":
        return VIN(l_q=config.l_q, impl=config.impl, **common)
    if config.model == "hypervin":
        return HyperVIN(l_q=config.l_q, hyper_kernel=config.hyper_kernel, impl=config.impl,
                        **common)
    if config.model == "dtvin":
        return DTVIN(l_q=config.l_q, hyper_kernel=config.hyper_kernel, impl=config.impl,
                     **common)
    return GPPN(gate=config.gppn_gate, impl=config.impl, **common)


SYMPLAN_MODELS = {"convgppn": (ConvGPPN, ReferenceConvGPPN), "symvin": (SymVIN, ReferenceSymVIN),
                  "symgppn": (SymGPPN, ReferenceSymGPPN)}


def _symplan_planner(config: PlannerConfig) -> nn.Module:
    """ConvGPPN, SymVIN or SymGPPN (or their plain versions for ``impl="reference"``)."""
    optimised, reference = SYMPLAN_MODELS[config.model]
    fields = dict(num_actions=config.num_actions, num_orientations=config.num_orientations,
                  k=config.k, f=config.f, l_h=config.l_h, dtype=compute_dtype(config.dtype),
                  l_q=config.l_q, equivariant_head=config.equivariant_head,
                  mechanism=config.mechanism,
                  group="trivial" if config.model == "convgppn" else config.group)
    if config.impl == "reference":
        return reference(**fields)
    return optimised(unroll=config.unroll, remat=config.remat, impl=config.impl, **fields)


def count_params(params) -> int:
    """Number of scalars in a parameter pytree (arrays or ShapeDtypeStructs)."""
    return int(sum(np.prod(leaf.shape, dtype=np.int64) for leaf in jax.tree.leaves(params)))


__all__ = ["ConvGPPN", "DTVIN", "GPPN", "HyperVIN", "PlannerConfig", "ReferenceConvGPPN",
           "ReferenceDTVIN", "ReferenceGPPN", "ReferenceHyperVIN", "ReferenceSymGPPN",
           "ReferenceSymVIN", "ReferenceVIN", "SymGPPN", "SymVIN", "VIN", "count_params",
           "make_planner", "resolve_impl"]
