"""The MJX biped: its model against the paper's numbers, its kinematics and measurements against MuJoCo's
own, and the closed loop on it (stands, walks, recovers)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import flexjax as fj
from sims import kinematics, robot
from sims.plant import BipedPlant, BipedState, angular_momentum, com_state
from sims.walk import simulate

jax.config.update("jax_enable_x64", True)

PLANT = BipedPlant()


def _standing(m, spec, com_height=1.0):
    """C MuJoCo data of the robot standing with its soles at (0, +-0.1, 0) and its CoM at (0, 0, com_height)."""
    d = mujoco.MjData(m)
    base = np.array([0.0, 0.0, com_height])
    for _ in range(20):
        d.qpos[:3], d.qpos[3:7] = base, [1, 0, 0, 0]
        for i, y in enumerate((0.1, -0.1)):
            hip = base + [0.0, (1 if i == 0 else -1) * spec.hip_width / 2, -spec.hip_drop]
            ankle = np.array([0.0, y, spec.ankle_height])
            d.qpos[7 + 6 * i: 13 + 6 * i] = np.asarray(kinematics.leg_ik(jnp.asarray(ankle - hip), spec.thigh,
                                                                          spec.shank))
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        base = base + ([0.0, 0.0, com_height] - d.subtree_com[1])
    return d


def test_model_matches_the_papers_robot():
    spec = PLANT.spec
    m = PLANT.models[0]
    assert m.body_subtreemass[1] == pytest.approx(25.5)
    assert m.nu == 12 and m.nv == 6 + 12
    d = _standing(m, spec)
    assert d.subtree_com[1, 2] == pytest.approx(1.0, abs=1e-9)  # omega^2 = 9.81 of Table 2
    feet = d.site_xpos
    assert np.allclose(feet[:, 2], 0.0, atol=1e-9) and np.allclose(feet[:, :2], [[0, 0.1], [0, -0.1]], atol=1e-9)
    q = d.qpos[7:]  # knees bent, every joint inside its range
    assert 0.3 < q[3] < 1.2 and np.all(q >= m.jnt_range[1:, 0]) and np.all(q <= m.jnt_range[1:, 1])
    # the contact spheres' rectangle holds the planner's single-support CoP box (Table 2)
    margins = np.asarray(fj.Params().cop_margins)
    assert spec.contacts[0] / 2 > max(margins[:2]) and spec.contacts[1] / 2 > max(margins[2:])
    assert np.allclose(np.abs(m.actuator_forcerange[:6, 1]), spec.torque)


def test_leg_ik_against_mujoco_forward_kinematics():
    spec = PLANT.spec
    m = PLANT.models[0]
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(5):
        r = np.array([rng.uniform(-0.25, 0.25), rng.uniform(-0.12, 0.12), -rng.uniform(0.6, 0.9)])
        q = np.asarray(kinematics.leg_ik(jnp.asarray(r), spec.thigh, spec.shank))
        d.qpos[:] = 0
        d.qpos[3] = 1
        d.qpos[7:13] = q
        mujoco.mj_kinematics(m, d)
        hip, ankle = d.xpos[m.body("left_hip_yaw").id], d.xpos[m.body("left_ankle").id]
        np.testing.assert_allclose(ankle - hip, r, atol=1e-9)
        np.testing.assert_allclose(d.xmat[m.body("left_foot").id].reshape(3, 3), np.eye(3), atol=1e-9)


def test_com_velocity_and_push_against_finite_differences():
    from mujoco import mjx

    m, mx = PLANT.models
    d = _standing(m, PLANT.spec)
    rng = np.random.default_rng(1)
    d.qvel[:] = 0.3 * rng.standard_normal(m.nv)
    dx = mjx.forward(mx, mjx.put_data(m, d))
    c, v = com_state(m, dx)
    h = 1e-6
    d2 = mjx.forward(mx, dx.replace(qpos=mjx_integrate(mx, dx, h)))
    np.testing.assert_allclose((np.asarray(com_state(m, d2)[0]) - np.asarray(c)) / h, v, atol=1e-5)
    # a push changes the CoM velocity by exactly dv, its position not at all
    pushed = PLANT.push(BipedState(dx, None, None, None), jnp.array([0.3, -0.1]))
    (c1, v1) = com_state(m, mjx.forward(mx, pushed.data))
    np.testing.assert_allclose(np.asarray(v1) - np.asarray(v), [0.3, -0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(c1, c, atol=1e-12)
    # and the plant measures it at once, before any physics step recomputes the bodies' velocities
    np.testing.assert_allclose(np.asarray(PLANT.measure(pushed)[1]) - np.asarray(v[:2]), [0.3, -0.1], atol=1e-12)


def test_angular_momentum_against_mujoco():
    """`angular_momentum` of MJX data equals MuJoCo's own centroidal angular momentum (`mj_subtreeVel`:
    subtree_angmom of the trunk, about the whole robot's CoM) in a random moving pose."""
    from mujoco import mjx

    m, mx = PLANT.models
    d = _standing(m, PLANT.spec)
    rng = np.random.default_rng(2)
    d.qpos[7:] += 0.2 * rng.standard_normal(12)
    d.qvel[:] = 0.5 * rng.standard_normal(m.nv)
    mujoco.mj_forward(m, d)
    mujoco.mj_subtreeVel(m, d)
    want = d.subtree_angmom[1].copy()
    assert np.linalg.norm(want) > 0.1  # the pose really turns
    got = np.asarray(angular_momentum(m, mjx.forward(mx, mjx.put_data(m, d))))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * (1 + np.linalg.norm(want)))


def mjx_integrate(mx, d, h):
    m = PLANT.models[0]
    q = np.asarray(d.qpos).copy()
    mujoco.mj_integratePos(m, q, np.asarray(d.qvel), h)
    return jnp.asarray(q)


def test_broken_model_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><geom type='sphere'/></worldbody></mujoco>")
    with pytest.raises(fj.ConfigError, match="cannot load"):
        robot.load(path=bad)
    wrong = tmp_path / "wrong.xml"
    wrong.write_text("<mujoco><worldbody><body><freejoint/><geom type='sphere' size='0.1'/></body></worldbody>"
                     "</mujoco>")
    with pytest.raises(fj.ConfigError, match="lacks"):
        robot.load(path=wrong)
    with pytest.raises(fj.ConfigError, match="cannot load"):
        robot.load(path=tmp_path / "missing.xml")


def test_sample_time_must_be_a_multiple_of_the_physics_step():
    params = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    config = fj.MPCConfig(N=16, T=0.1003)
    with pytest.raises(fj.FlexjaxError):
        simulate(fj.initial_state(params, config), params, config, 3)


def _walk(n_samples, push=None):
    params = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    config = fj.MPCConfig.fine()
    tr, body = simulate(fj.initial_state(params, config), params, config, n_samples, push)
    return jax.tree_util.tree_map(np.asarray, (tr, body)), params, config


def test_walks_20_s_at_0_4_mps_with_the_realised_cop_following_the_plan():
    (tr, body), params, config = _walk(400)
    np.testing.assert_allclose(tr.com[0], [0.0, 0.0], atol=1e-3)  # the plant starts at the gait's CoM state
    np.testing.assert_allclose(tr.com_vel[0], [0.0, 0.0], atol=1e-3)
    assert not tr.fallen.any()
    assert np.all(body.trunk[:, 2] > 0.9) and np.all(np.abs(body.tilt) < 0.15)
    # it walks at the reference speed: mean CoM velocity over the last 10 s
    assert np.mean(tr.com_vel[200:, 0]) == pytest.approx(0.4, abs=0.05)
    # the measured CoP of the contact forces follows the planner's CoP in single support
    single = tr.support > 0
    err = np.linalg.norm(body.cop - tr.cop, axis=1)[single]
    assert np.sqrt(np.mean(err ** 2)) < 0.03
    # the record's CoM height and joint torques: about the standing height, within the servos' limits
    assert np.all(np.abs(body.com_height - 1.0) < 0.05), (body.com_height.min(), body.com_height.max())
    limit = PLANT.models[0].actuator_forcerange[:, 1]
    assert np.all(np.abs(body.actuator_force) <= limit * (1 + 1e-9)) and body.angular_momentum.shape == (400, 3)


def test_sweep_spec_names_its_plant():
    from flexjax.sweep import SweepSpec

    assert SweepSpec(plant="mjx").key() != SweepSpec().key()
    assert SweepSpec(plant="lip").key() == SweepSpec().key()  # the LIP sweeps' keys are unchanged
    with pytest.raises(fj.ConfigError, match="plant"):
        SweepSpec(plant="robot")


@pytest.mark.slow
def test_sweep_on_the_biped_writes_the_lip_sweeps_table_and_resumes(tmp_path):
    import csv

    from flexjax.sweep import SweepSpec, run_sweep

    spec = SweepSpec(directions_deg=(90.0,), methods=("fixed",), plant="mjx", resolution_mps=0.1, v_max_mps=0.6,
                     window_s=2.0)
    lip = SweepSpec(directions_deg=(90.0,), methods=("fixed",), resolution_mps=0.1, v_max_mps=0.6, window_s=2.0)
    assert spec.key() != lip.key()
    run_sweep(spec, str(tmp_path), progress=False)
    rows = list(csv.DictReader(open(tmp_path / "sweep.csv")))
    run_sweep(lip, str(tmp_path / "lip"), progress=False)
    lip_rows = list(csv.DictReader(open(tmp_path / "lip" / "sweep.csv")))
    assert set(rows[0]) == set(lip_rows[0]) | {"plant"} and rows[0]["plant"] == "mjx"
    (row,) = rows
    assert row["reference_ok"] == "True"
    v = float(row["max_push_mps"])
    assert 0.1 <= v <= float(row["capture_limit_mps"])  # the robot walks, is pushed, recovers, never beyond the limit
    # a second run finds every chunk stored: the same table without simulating
    before = (tmp_path / "sweep.csv").read_text()
    run_sweep(spec, str(tmp_path), progress=False)
    assert (tmp_path / "sweep.csv").read_text() == before


def test_sim_render_rejects_bad_options(capsys):
    from flexjax.cli import main

    assert main(["sim", "render", "--duration", "-1"]) == 2
    assert "error" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: only the walking pushes are robot scenarios
        main(["sim", "render", "--scenario", "recover_one"])


@pytest.mark.slow
def test_sim_render_writes_its_pictures(tmp_path):
    import json

    from flexjax.cli import main

    assert main(["sim", "render", "--out", str(tmp_path), "--duration", "3", "--push", "0.1"]) == 0
    summary = json.loads((tmp_path / "render.json").read_text())
    assert summary["robot_fall_time_s"] == -1.0
    for name in ("walk.gif", "robot_vs_lip.png", "trajectory.npz"):
        assert (tmp_path / name).stat().st_size > 1000


@pytest.mark.slow
def test_gradient_through_the_robots_closed_loop_against_finite_differences():
    """d(measured CoM velocity after two samples)/d(push): reverse mode through the planner's QP solves
    and 50 MJX physics steps under the walking controller, against central differences of the same loop.
    MJX's constraint solver is reverse-differentiable with one Newton iteration (more run in a while_loop)."""
    import dataclasses

    from flexjax.closed_loop import loop_init, loop_step

    plant = BipedPlant(spec=dataclasses.replace(PLANT.spec, iterations=1))
    params = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    config = fj.MPCConfig.fine()
    init = fj.initial_state(params, config)

    def velocity(dv_x):
        push = fj.Push(dv=jnp.stack([dv_x, 0.02]), step=jnp.asarray(0), k=jnp.asarray(0))
        s = loop_init(init, config, plant)
        for i in range(2):
            s, _ = loop_step(s, i, params, config, push, plant)
        return plant.measure(s.plant)[1]

    f = jax.jit(velocity)
    J = np.asarray(jax.jit(jax.jacrev(velocity))(0.1))
    h = 1e-5
    fd = (np.asarray(f(0.1 + h)) - np.asarray(f(0.1 - h))) / (2 * h)
    assert np.all(np.isfinite(J)) and abs(J[0]) > 0.1  # a forward push speeds the CoM up
    np.testing.assert_allclose(J, fd, rtol=1e-3, atol=1e-4)
