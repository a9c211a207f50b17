"""ConvGPPN, SymVIN and SymGPPN: agreement with their plain versions, exact equivariance, the
group law, the refusals, and training through the shared engine.

The symmetries here are built independently of :mod:`jgppn.models.groups`: group elements as
2×2 integer matrices acting on moves, mazes turned by ``numpy.rot90``/``numpy.flip``, and the
action permutation of each element read off the exact planner's optimal actions on turned
mazes (never from a typed table).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgppn.models import PlannerConfig, make_planner
from jgppn.models.groups import Group, action_permutation, get_group
from jgppn.train.training import HParams, TrainConfig, make_train
from jgppn.worlds.mazes import generate_mazes
from jgppn.worlds.mechanisms import get_mechanism
from jgppn.worlds.planning import optimal_action_mask, optimal_distances

MIRROR = np.array([[1, 0], [0, -1]])  # (dy, dx) -> (dy, -dx): left-right
QUARTER = np.array([[0, -1], [1, 0]])  # (dy, dx) -> (-dx, dy): counter-clockwise on screen


def element_matrix(m: int, r: int) -> np.ndarray:
    """The linear map of moves of "mirror if m, then r quarter-turns"."""
    return np.linalg.matrix_power(QUARTER, r) @ np.linalg.matrix_power(MIRROR, m)


def turn(x: np.ndarray, m: int, r: int) -> np.ndarray:
    """The element on the two last axes of x (rows, columns), by numpy."""
    if m:
        x = np.flip(x, axis=-1)
    return np.rot90(x, k=r, axes=(-2, -1))


def elements(name):
    return [(m, r) for m in range(2 if name == "d4" else 1) for r in range(4)]


def regular_turn(f: np.ndarray, m: int, r: int, name: str) -> np.ndarray:
    """(L_g f)(x, h) = f(g⁻¹x, g⁻¹h) for regular fields f [B,S,S,C·|G|] (channel c·|G|+h),
    the group law taken from the matrices."""
    els = elements(name)
    mats = [element_matrix(*e) for e in els]
    g_inv = np.linalg.inv(element_matrix(m, r)).round().astype(int)
    source = [next(i for i, mk in enumerate(mats) if (mk == g_inv @ mh).all()) for mh in mats]
    fields = f.reshape(*f.shape[:-1], -1, len(els))[..., source].reshape(f.shape)
    return np.moveaxis(turn(np.moveaxis(fields, -1, 1), m, r), 1, -1)


def mazes_and_goals(mechanism, num=6, size=9, seed=0):
    mazes, goals = generate_mazes(jax.random.key(seed), num, size, mechanism)
    return np.asarray(mazes), np.asarray(goals)


def planner_permutation(mechanism, m, r):
    """The action permutation of element (m, r) as the exact planner sees it: action a at x in
    the original maze is optimal exactly where action perm[a] is at the turned x."""
    mazes, goals = mazes_and_goals(mechanism, num=12, size=11, seed=3)
    mask = np.asarray(optimal_action_mask(mechanism, mazes, goals))[:, :, 0]  # [N,A,S,S]
    turned = np.asarray(optimal_action_mask(mechanism, turn(mazes, m, r).copy(),
                                            turn(goals, m, r).copy()))[:, :, 0]
    dist = np.asarray(optimal_distances(mechanism, mazes, goals))[:, 0]
    states = (mazes == 1) & (dist > 0) & (dist < dist.max())  # free, not goal, reachable
    perm = []
    for a in range(mask.shape[1]):
        image = turn(mask[:, a], m, r)
        hits = [b for b in range(mask.shape[1])
                if (image == turned[:, b])[turn(states, m, r)].all()]
        assert len(hits) == 1, (mechanism, m, r, a, hits)
        perm.append(hits[0])
    return np.array(perm)


@pytest.mark.parametrize("name", ["c4", "d4"])
def test_group_law_matches_matrices_and_arrays(name):
    group = get_group(name)
    assert group.elements == tuple(elements(name))
    mats = [element_matrix(*e) for e in group.elements]
    for i, mi in enumerate(mats):
        for j, mj in enumerate(mats):
            assert (mats[group.product[i, j]] == mi @ mj).all()
        assert (mats[group.inverse[i]] @ mi == np.eye(2)).all()
    # the array action composes by the same law (T_{g1} T_{g2} = T_{g1·g2})
    image = np.arange(25.0).reshape(5, 5)
    for i, gi in enumerate(group.elements):
        for j, gj in enumerate(group.elements):
            both = turn(turn(image, *gj), *gi)
            assert (both == turn(image, *group.elements[group.product[i, j]])).all()


@pytest.mark.parametrize("mechanism", ["news", "moore"])
def test_action_permutations_are_the_exact_planners(mechanism):
    """The library reads permutations off the moves; the exact planner must agree."""
    library = action_permutation(get_mechanism(mechanism), get_group("d4"))
    for index, (m, r) in enumerate(get_group("d4").elements):
        assert (library[index] == planner_permutation(mechanism, m, r)).all(), (m, r)


def small(model, mechanism="news", **kw):
    return PlannerConfig(model=model, mechanism=mechanism, k=3, f=3, l_h=5, l_q=4, **kw)


# Every planner, group, head and position-only mechanism: logits of the engine's default form.
CASES = [("convgppn", "news", "d4", False), ("convgppn", "diffdrive", "d4", False)] + [
    (model, mech, group, head) for model in ("symvin", "symgppn") for mech in ("news", "moore")
    for group in ("c4", "d4") for head in (False, True)]
# ... and, for one case of each planner, gradients of "custom" and of "conv" with remat -1.
GRADIENT_CASES = [("convgppn", "moore", "d4", False), ("symvin", "news", "d4", True),
                  ("symgppn", "moore", "c4", True)]


def reference_and_params(model, mechanism, group, head):
    config = small(model, mechanism, group=group, equivariant_head=head)
    mazes, goals = mazes_and_goals(mechanism, num=2, size=7)
    reference = make_planner(dataclasses.replace(config, impl="reference"))
    params = reference.init(jax.random.key(1), mazes, goals)
    return config, reference, params, mazes, goals


@pytest.mark.parametrize(("model", "mechanism", "group", "head"), CASES)
def test_engine_form_agrees_with_the_plain_version(model, mechanism, group, head):
    """The engine's module (scan, filter banks) gives the reference's logits (a Python loop,
    group convolutions by transforming the input) for the same parameters."""
    config, reference, params, mazes, goals = reference_and_params(model, mechanism, group,
                                                                   head)
    np.testing.assert_allclose(make_planner(config).apply(params, mazes, goals),
                               reference.apply(params, mazes, goals), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(("model", "mechanism", "group", "head"), GRADIENT_CASES)
def test_engine_gradients_agree_with_the_plain_version(model, mechanism, group, head):
    config, reference, params, mazes, goals = reference_and_params(model, mechanism, group,
                                                                   head)
    weights = jax.random.normal(jax.random.key(2), reference.apply(params, mazes, goals).shape)

    def loss(module, p):
        return jnp.sum(module.apply(p, mazes, goals) * weights)

    want = jax.grad(lambda p: loss(reference, p))(params)
    for impl, remat in (("custom", 0), ("conv", -1)):
        module = make_planner(dataclasses.replace(config, impl=impl, remat=remat))
        grads = jax.jit(jax.grad(lambda p, m=module: loss(m, p)))(params)
        for got, ref in zip(jax.tree.leaves(grads), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(got, ref, rtol=1e-3, atol=1e-4)


def test_convgppn_reads_the_reward_at_every_step():
    """ConvGPPN with the trivial group: its parameters are plain convolutions whose sizes are
    the SymPlan recurrence's (the gate conv reads [R, h]: O + l_q channels to 4·l_q)."""
    config = small("convgppn")
    mazes, goals = mazes_and_goals("news", num=1, size=7)
    params = make_planner(config).init(jax.random.key(0), mazes, goals)["params"]
    shapes = {k: v.shape for k, v in params.items()}
    assert shapes == {"h_kernel": (3, 3, 2, 5), "h_bias": (5,), "r": (1, 1, 5, 1, 1),
                      "q0": (3, 3, 1, 1, 4), "gates": (3, 3, 5, 1, 16), "policy": (4, 4)}


@pytest.mark.parametrize("model", ["symvin", "symgppn"])
@pytest.mark.parametrize("mechanism", ["news", "moore"])
@pytest.mark.parametrize("group", ["c4", "d4"])
@pytest.mark.parametrize("head", [True, False])
def test_equivariance(model, mechanism, group, head):
    """For every element g: with the equivariant head, logits(g·maze) are g·logits(maze) with
    the action channels permuted as the exact planner permutes optimal actions; with the plain
    head the field it reads is equivariant (the regular-field action), its logits are not."""
    mazes, goals = mazes_and_goals(mechanism, num=2, size=9)
    els = elements(group)
    # the original mazes first, then each element's turned copies: one batch, one call
    batch = np.concatenate([mazes] + [turn(mazes, m, r) for m, r in els])
    goal_batch = np.concatenate([goals] + [turn(goals, m, r) for m, r in els])
    module = make_planner(small(model, mechanism, group=group, equivariant_head=head))
    params = module.init(jax.random.key(0), mazes, goals)
    logits, inner = jax.jit(lambda p, x, g: module.apply(p, x, g, return_intermediates=True))(
        params, batch, goal_batch)
    fields = np.asarray(inner["q"] if model == "symvin" else inner["h"][-1])
    logits = np.asarray(logits)[:, :, 0]  # [B,A,S,S]
    n = len(mazes)
    broken = 0.0
    for index, (m, r) in enumerate(els, start=1):
        turned = slice(index * n, (index + 1) * n)
        np.testing.assert_allclose(fields[turned], regular_turn(fields[:n], m, r, group),
                                   rtol=1e-4, atol=1e-5)
        want = np.zeros_like(logits[:n])
        want[:, planner_permutation(mechanism, m, r)] = turn(logits[:n], m, r)
        error = np.abs(logits[turned] - want).max()
        if head:
            assert error < 1e-4, ((m, r), error)
        broken = max(broken, error)
    if not head:  # the plain 1x1 readout is not equivariant: some element must break it
        assert broken > 1e-3


@pytest.mark.parametrize("model", ["symvin", "symgppn"])
@pytest.mark.parametrize("group", ["c4", "d4"])
def test_differential_drive_is_refused(model, group):
    with pytest.raises(ValueError, match="diffdrive") as err:
        PlannerConfig(model=model, mechanism="diffdrive", group=group)
    assert "mirroring is not a symmetry" in str(err.value) or group == "c4"


def test_bad_group_and_head_settings_are_named():
    with pytest.raises(ValueError, match="'p4m'"):
        PlannerConfig(model="symvin", group="p4m")
    with pytest.raises(ValueError, match="equivariant_head must be True or False"):
        PlannerConfig(model="symvin", equivariant_head=1)
    with pytest.raises(ValueError, match="'c8'"):
        Group("c8")


@pytest.mark.parametrize("model", ["convgppn", "symvin", "symgppn"])
def test_trains_through_the_engine(model, data):
    """One pure train(key, hparams) call per planner; vmapped over two seeds it matches the
    two runs made one at a time."""
    config = TrainConfig(planner=small(model, group="c4"), epochs=3, batch_size=16,
                         eval_batch_size=32)
    train = make_train(config, data)
    keys = jax.random.split(jax.random.key(5), 2)
    _, second = train(keys[1], HParams(learning_rate=1e-3))
    loss = np.asarray(second["train_loss"])
    assert np.isfinite(loss).all() and loss[-1] < loss[0]
    _, both = jax.vmap(train, in_axes=(0, None))(keys, HParams(learning_rate=1e-3))
    np.testing.assert_allclose(both["train_loss"][1], second["train_loss"], rtol=1e-5)


def test_cli_run_directory_evaluates_resumes_and_exports(dataset, tmp_path, capsys):
    """A SymGPPN run through the command line: its run directory evaluates, a second call
    resumes it to more epochs, and its selected planner exports and reads back with the
    group and head it was trained with."""
    import json

    from experiments import evaluate as evaluate_cli
    from experiments import train as train_cli
    from jgppn.train.run import fit
    from jgppn.weights import pretrained_models as pt
    from jgppn.worlds.data import load_dataset, save_dataset
    from tests.helpers import Killed, kill_after

    path = tmp_path / "news7.npz"
    save_dataset(dataset, path)
    flags = ["--model", "symgppn", "--group", "c4", "--equivariant-head", "--k", "3", "--f",
             "3", "--l-h", "4", "--l-q", "2", "--batch-size", "16", "--eval-batch-size", "32",
             "--quiet", "--data", str(path), "--out", str(tmp_path / "run")]
    config = TrainConfig(planner=PlannerConfig(model="symgppn", mechanism="news", k=3, f=3,
                                               l_h=4, l_q=2, group="c4",
                                               equivariant_head=True),
                         epochs=2, batch_size=16, eval_batch_size=32)
    with pytest.raises(Killed):  # stopped after its first epoch, as a kill would
        fit(config, load_dataset(str(path)), 0, str(tmp_path / "run"), progress=False,
            data_path=str(path), on_epoch=kill_after(1))
    assert train_cli.main(flags + ["--epochs", "2", "--resume"]) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["epochs_done"] == 2
    capsys.readouterr()
    assert evaluate_cli.main([str(tmp_path / "run"), "--data", str(path)]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["test"]["opt"] == pytest.approx(summary["test_opt"], abs=1e-6)
    pt.export(str(tmp_path / "run"), "sym", "a test planner", str(tmp_path / "out"),
              fresh_mazes=8)
    config, params = pt.read_planner(tmp_path / "out", "sym")
    assert (config.model, config.group, config.equivariant_head) == ("symgppn", "c4", True)
    mazes, goals = mazes_and_goals("news", num=1, size=7)
    assert make_planner(config).apply({"params": params}, mazes, goals).shape == (1, 4, 1, 7, 7)
