"""The symmetries of vnqp.data.symmetry against BoxDDP: a transformed problem, solved from the
transformed state, has the transformed value targets, features and the same optimal cost."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vnqp.data import features, value_targets
from vnqp.data.symmetry import SYMMETRIES, augment, check, gait_allows, get, robot_allows
from vnqp.gait import GaitConfig
from vnqp.ocp import OCPConfig, make_problem, solve
from vnqp.robot import robot_constants

OCP = OCPConfig()
T = 20


def _x0(seed):
    rng = np.random.default_rng(seed)
    lim = np.array([0.02, 0.02, 0.02, 0.1, 0.1, 0.1, 0.3, 0.3, 0.3, 0.5, 0.5, 0.5])
    x = rng.uniform(-1, 1, 12) * lim
    x[2] += 0.21
    return x


def transform_problem(ocp, sym):
    """The OCP seen after ``sym``: every per-leg array relabelled, vectors and the
    reference state with the symmetry's signs (written from the OCP's fields, not from the
    library's feature map)."""
    q = np.array(sym.vec)
    legs = list(sym.legs)
    lb = np.asarray(ocp.u_lb).reshape(-1, 4, 3)[:, legs] * q
    ub = np.asarray(ocp.u_ub).reshape(-1, 4, 3)[:, legs] * q
    return ocp._replace(
        inertia=q[:, None] * np.asarray(ocp.inertia) * q[None, :],
        foot_pos=np.asarray(ocp.foot_pos)[:, legs] * q,
        contact=np.asarray(ocp.contact)[:, legs],
        x_ref=np.asarray(ocp.x_ref) * sym.state_signs,
        r=np.asarray(ocp.r).reshape(4, 3)[legs].ravel(),
        u_lb=np.minimum(lb, ub).reshape(-1, 12), u_ub=np.maximum(lb, ub).reshape(-1, 12))


@pytest.fixture(scope="module")
def solved():
    """Per gait: the original and its three transforms, solved in one vmapped float64 call."""
    out = {}
    with jax.enable_x64(True):
        for name, seed in (("trot", 1), ("bound", 2)):
            gait = GaitConfig(name, cycle=0.4 if name == "trot" else 0.2).gait()
            x0, v_cmd = _x0(seed), np.array([0.35, -0.2])
            ocp = make_problem(gait, jnp.asarray(x0), jnp.asarray(v_cmd), OCP, horizon=T,
                               phase=0.3)
            syms = list(SYMMETRIES.values())
            probs = [ocp] + [transform_problem(ocp, s) for s in syms]
            x0s = [x0] + [s.state(x0) for s in syms]
            batch = jax.tree.map(lambda *a: jnp.stack([jnp.asarray(v) for v in a]), *probs)
            sol = jax.jit(jax.vmap(lambda o, x: solve(o, x, tolerance=1e-12,
                                                      max_iterations=200, hessian="full")))(
                batch, jnp.asarray(np.stack(x0s)))
            out[name] = (gait, ocp, x0, v_cmd, syms, jax.tree.map(np.asarray, sol))
    return out


@pytest.mark.parametrize("gait", ["trot", "bound"])
def test_transformed_problem_has_the_transformed_targets(solved, gait):
    _, ocp, x0, v_cmd, syms, sol = solved[gait]
    assert sol.converged.all()
    with jax.enable_x64(True):
        targets = [tuple(np.asarray(a) for a in value_targets(sol.Vx[k, 1], sol.Vxx[k, 1],
                                                              sol.xs[k, 1]))
                   for k in range(len(syms) + 1)]
    g0, V0 = targets[0]
    for k, s in enumerate(syms, start=1):
        # the optimal cost is invariant (relative 1e-9: the solves' tolerance)
        np.testing.assert_allclose(sol.cost[k], sol.cost[0], rtol=1e-9)
        np.testing.assert_allclose(sol.xs[k], s.state(sol.xs[0]), atol=1e-7)
        g, V = targets[k]
        g_ref, V_ref = s.targets(g0, V0)
        np.testing.assert_allclose(g, g_ref, rtol=1e-6, atol=1e-6 * np.abs(g0).max(),
                                   err_msg=s.name)
        np.testing.assert_allclose(V, V_ref, rtol=1e-6, atol=1e-6 * np.abs(V0).max(),
                                   err_msg=s.name)


@pytest.mark.parametrize("gait", ["trot", "bound"])
def test_features_of_the_transformed_state_and_plan(solved, gait):
    """φ from the transformed state, feet, contacts, command and switch times (by the
    library's features()) equals the symmetry's map of φ."""
    _, ocp, x0, v_cmd, syms, _ = solved[gait]
    rng = np.random.default_rng(0)
    tts = rng.uniform(0, 0.2, 4)
    feet0, c0 = np.asarray(ocp.foot_pos[0]), np.asarray(ocp.contact[0])
    with jax.enable_x64(True):
        phi = np.asarray(features(jnp.asarray(x0), feet0, c0, v_cmd, tts))
        for s in syms:
            new = features(jnp.asarray(s.state(x0)), s.feet(feet0), s.per_leg(c0),
                           v_cmd * np.array(s.vec[:2]), s.per_leg(tts))
            np.testing.assert_allclose(s.features(phi), np.asarray(new), atol=1e-15,
                                       err_msg=s.name)


def test_the_foothold_planner_is_equivariant():
    """make_problem at the transformed state and command, at the gait phase the relabelling
    shifts to, plans the transformed footholds and contacts (so a transformed sample is
    one the controller meets)."""
    with jax.enable_x64(True):
        for name in ("trot", "bound", "pace"):
            gait = GaitConfig(name).gait()
            x0, v = _x0(3), np.array([0.4, 0.25])
            ocp = make_problem(gait, jnp.asarray(x0), jnp.asarray(v), OCP, horizon=T,
                               phase=0.3)
            off = np.asarray(gait.offsets)
            for s in SYMMETRIES.values():
                shift = float(off[list(s.legs)][0] - off[0])
                new = make_problem(gait, jnp.asarray(s.state(x0)), jnp.asarray(v * s.vec[:2]),
                                   OCP, horizon=T, phase=0.3 + shift)
                ref = transform_problem(ocp, s)
                np.testing.assert_array_equal(np.asarray(new.contact), ref.contact)
                np.testing.assert_allclose(np.asarray(new.foot_pos), ref.foot_pos, atol=1e-12,
                                           err_msg=f"{name} {s.name}")
                np.testing.assert_allclose(np.asarray(new.x_ref), ref.x_ref, atol=1e-15)


def test_which_gaits_and_robots_allow_them():
    for name in ("trot", "bound", "pace", "pronk"):
        assert all(gait_allows(GaitConfig(name).gait(), s) for s in SYMMETRIES.values())
    # one leg out of phase: the relabelled offsets differ by more than one shift
    lame = GaitConfig("trot").gait()._replace(offsets=(0.0, 0.5, 0.5, 0.25))
    assert not any(gait_allows(lame, s) for s in SYMMETRIES.values())
    solo = robot_constants("solo12")
    assert all(robot_allows(solo, s) for s in SYMMETRIES.values())
    # a CoM 1 cm ahead of the hips' centre: no turn and no fore-aft mirror, the side mirror
    ahead = dataclasses.replace(solo, shoulders=solo.shoulders - [0.01, 0, 0],
                                nominal_feet=solo.nominal_feet - [0.01, 0, 0])
    assert [robot_allows(ahead, s) for s in SYMMETRIES.values()] == [False, True, False]
    tilted = dataclasses.replace(solo, inertia=solo.inertia + 1e-3 * (np.eye(3)[[2, 1, 0]]))
    assert not robot_allows(tilted, get("turn"))  # I_xz ≠ 0
    go2 = robot_constants("go2")  # CoM 3.4 mm ahead of the hips' centre, I_xz ≠ 0
    assert [robot_allows(go2, s) for s in SYMMETRIES.values()] == [False, True, False]


def test_check_names_the_bad_symmetry():
    with pytest.raises(ValueError, match="unknown symmetry 'spin'"):
        check(["spin"], GaitConfig("trot"), "solo12")
    with pytest.raises(ValueError, match="must not repeat"):
        check(["turn", "turn"], GaitConfig("trot"), "solo12")
    assert [s.name for s in check(["mirror_y", "turn"], GaitConfig("bound"), "solo12")] == \
        ["mirror_y", "turn"]


def test_augment_is_a_group_action():
    """Each symmetry is an involution on φ and the targets; mirror_x = turn ∘ mirror_y;
    augment stacks the copies after the rows."""
    rng = np.random.default_rng(1)
    phi = rng.normal(size=(5, 32))
    g = rng.normal(size=(5, 6))
    V = rng.normal(size=(5, 6, 6))
    V = V + np.swapaxes(V, 1, 2)
    turn, my, mx = (SYMMETRIES[k] for k in ("turn", "mirror_y", "mirror_x"))
    for s in (turn, my, mx):
        np.testing.assert_array_equal(s.features(s.features(phi)), phi)
        g2, V2 = s.targets(*s.targets(g, V))
        np.testing.assert_array_equal(g2, g)
        np.testing.assert_array_equal(V2, V)
    np.testing.assert_array_equal(turn.features(my.features(phi)), mx.features(phi))
    f, ga, Va = augment(phi, g, V, [turn, mx])
    assert f.shape == (15, 32) and ga.shape == (15, 6) and Va.shape == (15, 6, 6)
    np.testing.assert_array_equal(f[5:10], turn.features(phi))
    np.testing.assert_array_equal(Va[10:], mx.targets(g, V)[1])


def _recorded(n_traj, robot="solo12", seed=0):
    """A synthetic 32-feature dataset whose manifest records a trot on ``robot``."""
    from types import SimpleNamespace

    from vnqp.ocp import problem_record
    from vnqp.valuenet.testing import synthetic_dataset

    d = synthetic_dataset(n_traj, 10, feature_dim=32, seed=seed)
    problem = problem_record(GaitConfig("trot"), dataclasses.replace(OCP, robot=robot))
    return SimpleNamespace(features=d.features, g=d.g, Vvv=d.Vvv, traj_id=d.traj_id,
                           manifest={"config": {"problem": problem}}, manifest_hash="")


def test_training_adds_the_symmetric_copies_of_the_training_split(tmp_path):
    """With all three symmetries an epoch has 4× the steps, validation is unchanged and the
    feature normaliser (fitted on the copies too) is invariant under every symmetry."""
    from vnqp.valuenet import TrainConfig, ValueNetConfig, split_by_trajectory, train

    data = _recorded(16)
    base = dict(model=ValueNetConfig(width=8, depth=1), epochs=1, batch_size=16, log_every=0)
    plain = train(TrainConfig(**base, symmetries=[]), data)
    sym = train(TrainConfig(**base, symmetries=list(SYMMETRIES)), data)
    assert sym.symmetries_used == tuple(SYMMETRIES) and plain.symmetries_used == ()
    tr, va = split_by_trajectory(data.traj_id, 0.1, 0)
    assert plain.steps_per_epoch == len(tr) // 16
    assert sym.steps_per_epoch == 4 * len(tr) // 16
    np.testing.assert_array_equal(sym.train_index, tr)
    np.testing.assert_array_equal(sym.val_index, va)
    mean = np.asarray(sym.params.features.mean)
    for s in SYMMETRIES.values():
        np.testing.assert_allclose(s.features(mean), mean, atol=1e-12 * np.abs(mean).max())
    assert not np.allclose(get("turn").features(np.asarray(plain.params.features.mean)),
                           np.asarray(plain.params.features.mean))
    # the default, "auto": every symmetry that holds for the dataset's gait and robot
    auto = train(TrainConfig(**base), data)
    assert auto.symmetries_used == tuple(SYMMETRIES)
    same = jax.tree_util.tree_all(jax.tree.map(
        lambda a, b: np.array_equal(np.asarray(a), np.asarray(b)), auto.params.net,
        sym.params.net))
    assert same
    assert train(TrainConfig(**base), _recorded(16, robot="go2")).symmetries_used == \
        ("mirror_y",)
    unrecorded = _recorded(16)
    unrecorded.manifest = {}
    assert train(TrainConfig(**base), unrecorded).symmetries_used == ()


def test_symmetries_that_do_not_hold_fail_at_start():
    from vnqp.apps.config import Config
    from vnqp.valuenet import TrainConfig, ValueNetConfig, train

    with pytest.raises(ValueError, match="unknown symmetry 'spin'"):
        Config(valuenet=TrainConfig(symmetries=["spin"])).validate()
    with pytest.raises(ValueError, match="'auto' stands alone"):
        Config(valuenet=TrainConfig(symmetries=["auto", "turn"])).validate()
    Config(ocp=dataclasses.replace(OCP, robot="go2")).validate()  # auto: what holds
    go2 = Config(ocp=dataclasses.replace(OCP, robot="go2"),
                 valuenet=TrainConfig(symmetries=["mirror_y", "turn"]))
    with pytest.raises(ValueError, match="symmetry 'turn' does not hold for robot 'go2'"):
        go2.validate()
    cfg = TrainConfig(model=ValueNetConfig(width=8, depth=1), epochs=1, batch_size=16,
                      log_every=0, symmetries=["turn"])
    with pytest.raises(ValueError, match="robot 'go2'"):  # the dataset's robot decides
        train(cfg, _recorded(8, robot="go2"))
    unrecorded = _recorded(8)
    unrecorded.manifest = {}
    with pytest.raises(ValueError, match="records its gait and robot"):
        train(cfg, unrecorded)


def test_full_targets_of_the_copies_reduce_to_the_transformed_targets():
    """targets=full: the copies' 156 targets, reduced at the transformed φ by the
    controller's reduce_full, give the transformed (g, V^vv) of the original's."""
    from types import SimpleNamespace

    from vnqp.valuenet.data import full_targets_of
    from vnqp.valuenet.model import reduce_full

    rng = np.random.default_rng(4)
    n = 6
    Vxx = rng.normal(size=(n, 12, 12))
    x0 = np.stack([_x0(k) for k in range(n)])
    ds = SimpleNamespace(
        x0=x0, manifest={}, extra={"Vx1": rng.normal(size=(n, 12)),
                                   "Vxx1": Vxx + np.swapaxes(Vxx, 1, 2),
                                   "x1": x0 + 0.004 * np.concatenate(
                                       [x0[:, 6:], np.zeros((n, 6))], axis=1)})
    rows = np.array([0, 2, 5])
    names = list(SYMMETRIES)
    y = full_targets_of(ds, names, rows)
    assert y.shape == (n + len(names) * len(rows), 156)
    tts = rng.uniform(0, 0.2, (n, 4))
    with jax.enable_x64(True):
        phi = np.stack([np.asarray(features(jnp.asarray(x0[i]), rng.normal(size=(4, 3)),
                                            np.ones(4), np.array([0.3, 0.1]), tts[i]))
                        for i in range(n)])[rows]
        g0, V0 = (np.asarray(a) for a in reduce_full(phi, jnp.asarray(y[rows])))
        for k, s in enumerate(SYMMETRIES.values()):
            copy = y[n + k * len(rows): n + (k + 1) * len(rows)]
            g, V = (np.asarray(a) for a in reduce_full(s.features(phi), jnp.asarray(copy)))
            g_ref, V_ref = s.targets(g0, V0)
            np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12, err_msg=s.name)
            np.testing.assert_allclose(V, V_ref, rtol=1e-12, atol=1e-12, err_msg=s.name)
