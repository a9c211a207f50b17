"""The GPPN authors' PyTorch checkpoints as jgppn parameters, and back.

The authors' training script saves ``torch.save({"model": state_dict, "best_model":
state_dict, ...curves})`` of its VIN / GPPN ``Planner`` modules to ``.pth``. This module maps
such a ``state_dict`` (PyTorch key names, PyTorch layouts) to the parameter tree of the jgppn
planner of a :class:`~jgppn.models.PlannerConfig` and back, so that

- ``params_from_state_dict(read_state_dict("planner.final.pth"), config)`` evaluates a model
  trained with their code in jgppn (same logits, checked against fixtures made by running
  their modules: ``tests/fixtures/authors_*.npz``);
- ``write_state_dict("gppn.pth", state_dict_from_params(params, config))`` gives a file whose
  ``["best_model"]`` their modules load with ``load_state_dict``.

The same arrays stored as ``.npz`` under the state_dict's key names (``"lstm.weight_ih"``,
...) need no PyTorch; only reading or writing ``.pth`` imports torch (the ``torch`` extra:
``pip install 'jgppn[torch]'``).

Layouts (torch -> jgppn):

- conv weights ``[C_out, C_in, F, F]`` -> HWIO ``[F, F, C_in, C_out]``; biases as they are;
- ``LSTMCell`` ``weight_ih [4·l_h, 1]`` / ``weight_hh [4·l_h, l_h]`` -> transposed ``w_ih
  [1, 4·l_h]`` / ``w_hh [l_h, 4·l_h]``; the gate order (i, f, g, o) is the same on both sides
  and jgppn keeps both biases (``b_ih``, ``b_hh``; its fused tanh-form recurrence adds them);
- the policy conv's output channel is ``o·A + a`` (orientation-major) in theirs and ``a·O + o``
  (action-major) in jgppn: the channels are permuted (a no-op when O = 1);
- VIN's q channels are ``o·l_q + j`` in both (their ``q.view(B, O, l_q, S, S)``): no change.

Their GPPN is the single-gate model; jgppn's full ConvLSTM gate and Hyper-VIN have no
counterpart there and are refused.
"""

from __future__ import annotations

import importlib
import os
import pickle
import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from jgppn.io.fileio import atomic_open
from jgppn.models import PlannerConfig

TORCH_EXTRA = "pip install 'jgppn[torch]'"
CHECKPOINT_KEYS = ("best_model", "model")


class StateDictError(ValueError):
    """A state_dict or parameter tree that does not fit the configuration; names the key."""


@dataclass(frozen=True)
class _Entry:
    """One tensor: its state_dict key, jgppn parameter path, layout kind and torch shape."""

    key: str
    path: tuple[str, ...]
    kind: str  # "conv" | "policy" | "matrix" (transposed) | "vector"
    shape: tuple[int, ...]


def _layout(config: PlannerConfig) -> tuple[_Entry, ...]:
    """The authors' state_dict of ``config``'s planner, in their ``state_dict()`` order."""
    if config.model == "hypervin":
        raise StateDictError("the authors' code has no Hyper-VIN: no state_dict to map")
    if config.model not in ("vin", "gppn"):
        raise StateDictError(f"the authors' code has no {config.model!r} planner: no "
                             f"state_dict to map")
    if config.model == "gppn" and config.gppn_gate != "single":
        raise StateDictError(f"the authors' GPPN is the single-gate model; gppn_gate="
                             f"{config.gppn_gate!r} has no state_dict there")
    o, a, f, lh, lq = (config.num_orientations, config.num_actions, config.f, config.l_h,
                       config.l_q)
    if config.model == "vin":
        return (
            _Entry("w", ("w",), "conv", (lq * o, o, f, f)),
            _Entry("h.weight", ("h", "kernel"), "conv", (lh, o + 1, 3, 3)),
            _Entry("h.bias", ("h", "bias"), "vector", (lh,)),
            _Entry("r.weight", ("r", "kernel"), "conv", (o, lh, 1, 1)),
            _Entry("q.weight", ("q",), "conv", (lq * o, o, f, f)),
            _Entry("policy.weight", ("policy", "kernel"), "policy", (a * o, lq * o, 1, 1)),
        )
    return (
        _Entry("hid.weight", ("hid", "kernel"), "conv", (lh, o + 1, 3, 3)),
        _Entry("hid.bias", ("hid", "bias"), "vector", (lh,)),
        _Entry("h0.weight", ("h0", "kernel"), "conv", (lh, lh, 3, 3)),
        _Entry("h0.bias", ("h0", "bias"), "vector", (lh,)),
        _Entry("c0.weight", ("c0", "kernel"), "conv", (lh, lh, 3, 3)),
        _Entry("c0.bias", ("c0", "bias"), "vector", (lh,)),
        _Entry("conv.weight", ("conv_x", "kernel"), "conv", (1, lh, f, f)),
        _Entry("conv.bias", ("conv_x", "bias"), "vector", (1,)),
        _Entry("lstm.weight_ih", ("lstm", "w_ih"), "matrix", (4 * lh, 1)),
        _Entry("lstm.weight_hh", ("lstm", "w_hh"), "matrix", (4 * lh, lh)),
        _Entry("lstm.bias_ih", ("lstm", "b_ih"), "vector", (4 * lh,)),
        _Entry("lstm.bias_hh", ("lstm", "b_hh"), "vector", (4 * lh,)),
        _Entry("policy.weight", ("policy", "kernel"), "policy", (a * o, lh, 1, 1)),
    )


def _policy_order(num_actions: int, num_orientations: int) -> np.ndarray:
    """``order[a·O + o] = o·A + a``: the torch channel of each jgppn policy channel."""
    a, o = np.meshgrid(np.arange(num_actions), np.arange(num_orientations), indexing="ij")
    return (o * num_actions + a).reshape(-1)


def _jgppn_shape(entry: _Entry) -> tuple[int, ...]:
    if entry.kind in ("conv", "policy"):
        c_out, c_in, f, _ = entry.shape
        return (f, f, c_in, c_out)
    if entry.kind == "matrix":
        return entry.shape[::-1]
    return entry.shape


def _to_jgppn(entry: _Entry, array: np.ndarray, order: np.ndarray) -> np.ndarray:
    if entry.kind == "policy":
        array = array[order]
    if entry.kind in ("conv", "policy"):
        return np.ascontiguousarray(array.transpose(2, 3, 1, 0))
    if entry.kind == "matrix":
        return np.ascontiguousarray(array.T)
    return array.copy()


def _to_torch(entry: _Entry, array: np.ndarray, order: np.ndarray) -> np.ndarray:
    if entry.kind in ("conv", "policy"):
        array = array.transpose(3, 2, 0, 1)
    elif entry.kind == "matrix":
        array = array.T
    if entry.kind == "policy":
        torch_array = np.empty_like(array)
        torch_array[order] = array
        array = torch_array
    return np.ascontiguousarray(array)


def _describe(config: PlannerConfig) -> str:
    extra = f" l_q={config.l_q}" if config.model == "vin" else ""
    return (f"model={config.model!r} mechanism={config.mechanism!r} f={config.f} "
            f"l_h={config.l_h}{extra}")


def _check_keys(have, want, what: str, config: PlannerConfig, shape_of) -> None:
    missing = [k for k in want if k not in have]
    unexpected = [k for k in have if k not in want]
    if missing:
        listed = ", ".join(f"{k!r} (expected shape {want[k]})" for k in missing)
        raise StateDictError(f"{what} lacks {listed} for {_describe(config)}")
    if unexpected:
        listed = ", ".join(f"{k!r} (shape {shape_of(k)})" for k in unexpected)
        raise StateDictError(f"{what} has unexpected {listed} for {_describe(config)}")


def _float_array(value, name: str) -> np.ndarray:
    array = np.asarray(value)
    if not np.issubdtype(array.dtype, np.floating):
        raise StateDictError(f"{name} holds {array.dtype} values, expected floats")
    return array.astype(np.float32)


def params_from_state_dict(state_dict: Mapping, config: PlannerConfig) -> dict:
    """jgppn parameters of ``config``'s planner from the authors' ``state_dict``.

    ``state_dict``: {PyTorch key: array-like} (numpy arrays, or anything ``np.asarray``
    reads). Returns the nested parameter dict that ``make_planner(config).apply({"params":
    p}, mazes, goal_maps)`` takes, float32 numpy leaves. A missing or unexpected key or a
    wrong shape raises :class:`StateDictError` naming the key and the shapes.
    """
    entries = _layout(config)
    want = {e.key: e.shape for e in entries}
    _check_keys(state_dict, want, "state_dict", config,
                lambda k: tuple(np.shape(state_dict[k])))
    order = _policy_order(config.num_actions, config.num_orientations)
    params: dict = {}
    for entry in entries:
        array = _float_array(state_dict[entry.key], f"state_dict[{entry.key!r}]")
        if array.shape != entry.shape:
            raise StateDictError(f"state_dict[{entry.key!r}] has shape {array.shape}, expected "
                                 f"{entry.shape} for {_describe(config)}")
        node = params
        for name in entry.path[:-1]:
            node = node.setdefault(name, {})
        node[entry.path[-1]] = _to_jgppn(entry, array, order)
    return params


def _flatten(tree, prefix=()) -> dict:
    """{("a", "b"): leaf} of a nested mapping of arrays."""
    if isinstance(tree, Mapping):
        out = {}
        for name, sub in tree.items():
            out.update(_flatten(sub, (*prefix, str(name))))
        return out
    return {prefix: tree}


def state_dict_from_params(params, config: PlannerConfig) -> dict[str, np.ndarray]:
    """The authors' ``state_dict`` (float32 numpy, their key order) of jgppn ``params``.

    ``params``: the planner's parameter tree (``variables["params"]``, jax or numpy leaves).
    Their ``Planner(num_orient, num_actions, args)`` loads it (as torch tensors, see
    :func:`write_state_dict`) with ``load_state_dict``. A missing or unexpected parameter or
    a wrong shape raises :class:`StateDictError` naming the parameter path and the shapes.
    """
    entries = _layout(config)
    flat = _flatten(params)
    by_path = {"/".join(e.path): e for e in entries}
    have = {"/".join(p): leaf for p, leaf in flat.items()}
    want = {name: _jgppn_shape(e) for name, e in by_path.items()}
    _check_keys(have, want, "params", config, lambda k: tuple(np.shape(have[k])))
    order = _policy_order(config.num_actions, config.num_orientations)
    state = {}
    for name, entry in by_path.items():
        array = _float_array(have[name], f"params[{name!r}]")
        if array.shape != want[name]:
            raise StateDictError(f"params[{name!r}] has shape {array.shape}, expected "
                                 f"{want[name]} for {_describe(config)}")
        state[entry.key] = _to_torch(entry, array, order)
    return {e.key: state[e.key] for e in entries}


def _import_torch(action: str):
    try:
        return importlib.import_module("torch")
    except ImportError as err:
        raise ModuleNotFoundError(
            f"{action} needs PyTorch, which is not installed: {TORCH_EXTRA} (or store the "
            "state_dict's arrays as .npz under its key names, which needs no torch)") from err


# numpy objects that the authors' checkpoints hold beside the tensors (their curves are
# lists of numpy floats): allowed when unpickling; nothing else is. numpy 2 renamed numpy.core
# to numpy._core, and checkpoints written under numpy 1 name the old module.
_NUMPY_GLOBALS = frozenset(f"numpy.{core}multiarray.{name}" for core in ("core.", "_core.")
                           for name in ("scalar", "_reconstruct")) | {"numpy.dtype",
                                                                      "numpy.ndarray"}


def _numpy_global(name: str):
    """The numpy object a pickle global names, or None if it is not an allowed one."""
    if name not in _NUMPY_GLOBALS and not name.startswith("numpy.dtypes."):
        return None
    module, _, attr = name.rpartition(".")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            return getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError):
            return None


def _torch_load(torch, path: str):
    """``torch.load`` with ``weights_only=True``, also allowing numpy scalars and dtypes."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
        allowed = [_numpy_global(n) for n in names]
        refused = [n for n, g in zip(names, allowed, strict=True) if g is None]
        if refused:
            raise StateDictError(f"{path}: holds objects other than tensors, numbers and numpy "
                                 f"scalars ({', '.join(refused)}); not unpickling it") from None
        # unpickling np.dtype("float64") builds its DType class (numpy.dtypes.Float64DType),
        # which the scan above does not list
        allowed += [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")]
        with torch.serialization.safe_globals(allowed):
            return torch.load(path, map_location="cpu", weights_only=True)


def _is_state_dict(obj, torch) -> bool:
    return (isinstance(obj, Mapping) and len(obj) > 0
            and all(isinstance(v, torch.Tensor) for v in obj.values()))


def read_state_dict(path: str | os.PathLike, key: str = "best_model") -> dict[str, np.ndarray]:
    """A state_dict's arrays from ``.pth`` (needs torch) or ``.npz`` (does not).

    ``.pth``: the authors' ``{"model": ..., "best_model": ..., curves}`` dict, whose ``key``
    entry is read (``"best_model"``, the best-by-validation model, or ``"model"``, the last
    epoch's), or a bare ``state_dict``. ``.npz``: one array per state_dict key (``key`` is
    not used). Floating tensors come back as float32 numpy arrays.
    """
    path = os.fspath(path)
    if key not in CHECKPOINT_KEYS:
        raise StateDictError(f"unknown checkpoint key {key!r}; expected one of "
                             f"{CHECKPOINT_KEYS}")
    if not os.path.exists(path):
        raise StateDictError(f"{path}: no such checkpoint file")
    if path.endswith(".npz"):
        with np.load(path, allow_pickle=False) as archive:
            return {name: archive[name] for name in archive.files}
    if not path.endswith((".pth", ".pt")):
        raise StateDictError(f"{path}: expected a .pth/.pt (PyTorch) or .npz checkpoint")
    torch = _import_torch(f"reading {path}")
    obj = _torch_load(torch, path)
    if isinstance(obj, Mapping) and key in obj:
        state = obj[key]
        if not _is_state_dict(state, torch):
            raise StateDictError(f"{path}: entry {key!r} is not a state_dict of tensors")
    elif _is_state_dict(obj, torch):
        state = obj
    else:
        names = sorted(map(str, obj)) if isinstance(obj, Mapping) else type(obj).__name__
        raise StateDictError(f"{path}: no {key!r} entry (it holds {names})")
    return {name: (t.detach().cpu().to(torch.float32) if t.is_floating_point()
                   else t.detach().cpu()).numpy() for name, t in state.items()}


def write_state_dict(path: str | os.PathLike, state_dict: Mapping) -> None:
    """Write ``state_dict`` atomically: ``.npz`` (numpy, no torch) or ``.pth``.

    ``.pth`` (needs torch) is the authors' checkpoint form, ``{"model": sd, "best_model":
    sd}`` of torch tensors, which their ``--load-file`` and :func:`read_state_dict` read.
    """
    path = os.fspath(path)
    arrays = {name: np.ascontiguousarray(value) for name, value in state_dict.items()}
    if path.endswith(".npz"):
        with atomic_open(path) as fh:
            np.savez(fh, **arrays)
        return
    if not path.endswith((".pth", ".pt")):
        raise StateDictError(f"{path}: expected a .pth/.pt (PyTorch) or .npz path")
    torch = _import_torch(f"writing {path}")
    tensors = {name: torch.from_numpy(array.copy()) for name, array in arrays.items()}
    with atomic_open(path) as fh:
        torch.save({"model": tensors, "best_model": dict(tensors)}, fh)


def load_params(path: str | os.PathLike, config: PlannerConfig, key: str = "best_model"):
    """:func:`params_from_state_dict` of :func:`read_state_dict` (``path``, ``key``)."""
    state = read_state_dict(path, key)
    try:
        return params_from_state_dict(state, config)
    except StateDictError as err:
        raise StateDictError(f"{os.fspath(path)}: {err}") from None
