"""Simulated trials: ample internal force holds (A), none drops (D), the unperturbed
forces are the planned ones, MJX agrees with MuJoCo's C engine on the same model
and inputs, per-trial model edits equal a scene compiled with them, and trials
repeat exactly with a seed."""

import json

import mujoco
import numpy as np
import pytest

from jaxgrasp import data
from jaxgrasp.paper import fig7, table2
from jaxgrasp.sim import mjx_trials, object_edits, plans, simulate

HAND_XML = data.path("hands", "kanazawa_standin.xml").read_text()
TIPS = ("thumb_distal", "index_distal", "middle_distal")
# A short trial for MJX on the CPU: 0.5 s of 1 ms steps.
SHORT = simulate.Schedule(close_s=0.1, settle_s=0.1, lift_s=0.2, hold_s=0.1, lift_m=0.02)


@pytest.fixture(scope="module")
def grasp():
    hand, obj = table2.standin_hand(), table2.cylinder()
    q = np.asarray(hand.mj.key("table2").qpos)
    planned = plans.plan(hand, obj, q, (0, 1, 2), {"model": "fpc", "load": 1.0}, "uncertain")
    scene = simulate.build_scene(HAND_XML, obj, hand.joint_names, TIPS)
    return hand, obj, q, planned, scene


def _one(q, q_desired):
    return simulate.TrialInputs(q=q[None], q_desired=q_desired[None], object_offset=np.zeros((1, 3)),
                                weight=np.ones(1), cm_offset=np.zeros((1, 3)))


def _three_trials(q, planned):
    """The planned inputs, no squeeze, and the planned inputs on a displaced,
    lighter object with its CM moved."""
    return simulate.TrialInputs(
        q=np.stack([q, q, q]), q_desired=np.stack([q + planned.offset, q, q + planned.offset]),
        object_offset=np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.002, 0.0, -0.001]]),
        weight=np.array([1.0, 1.0, 0.6]), cm_offset=np.array([[0, 0, 0], [0, 0, 0],
                                                             [0.003, 0.0, 0.0]], float))


def test_proposed_inputs_lift_with_the_planned_forces(grasp):
    _, _, q, planned, scene = grasp
    out = simulate.simulate(scene, _one(q, q + planned.offset), engine="c")
    assert out.group == ["A"] and out.status == ["simulated"]
    assert out.height[0, -1] > 0.9 * simulate.Schedule().lift_m and out.tilt_deg[0] < 5.0
    np.testing.assert_allclose(out.normal_forces[0], planned.normal, rtol=0.10)  # (29)'s plan


def test_no_internal_force_never_lifts(grasp):
    _, _, q, _, scene = grasp
    out = simulate.simulate(scene, _one(q, q), engine="c")
    assert out.group == ["D"] and abs(out.height[0, -1]) < 1e-3


def test_mjx_agrees_with_the_c_engine_and_repeats(grasp):
    _, _, q, planned, scene = grasp
    inputs = _three_trials(q, planned)
    c = simulate.simulate(scene, inputs, SHORT, engine="c")
    lines = []
    # float32 physics (the default), 2 chunks of 2 trials: one compiled program.
    mjx = simulate.simulate(scene, inputs, SHORT, engine="mjx", chunk_size=2, stage=lines.append)
    assert c.group[:2] == ["A", "D"] and mjx.group == c.group
    assert (mjx.engine, mjx.precision) == ("mjx", "float32")
    np.testing.assert_allclose(mjx.height, c.height, atol=2e-4)
    np.testing.assert_allclose(mjx.normal_forces, c.normal_forces, rtol=0.02, atol=1e-3)
    assert lines[0].startswith("compiling") and lines[-1].startswith("3 trials in")
    again = simulate.simulate(scene, inputs, SHORT, engine="mjx", chunk_size=2, stage=lines.append)
    np.testing.assert_array_equal(again.height, mjx.height)
    assert not any(line.startswith("compiling") for line in lines[3:])  # compiled once


def test_c_engine_on_every_core_equals_the_one_trial_loop(grasp):
    """mujoco.rollout on a thread pool computes the trials of the mj_step loop:
    the same heights and tilt, the fingertip forces to the solver's tolerance,
    whatever the number of threads."""
    _, _, q, planned, scene = grasp
    inputs = simulate.draw_trials(q, q + planned.offset, 5, seed=3, perturbation=simulate.Perturbation(
        p_max=0.003, cm_box=(0.003, 0.003, 0.003)))
    serial = simulate.simulate(scene, inputs, SHORT, engine="c-serial")
    pooled = simulate.simulate(scene, inputs, SHORT, engine="c", threads=2)
    alone = simulate.simulate(scene, inputs, SHORT, engine="c", threads=1)
    assert (serial.engine, pooled.engine) == ("c-serial", "c")
    np.testing.assert_array_equal(pooled.height, serial.height)
    np.testing.assert_allclose(pooled.tilt_deg, serial.tilt_deg, atol=1e-8)
    np.testing.assert_allclose(pooled.normal_forces, serial.normal_forces, rtol=1e-4, atol=1e-5)
    assert pooled.group == serial.group and len(set(serial.group)) >= 1
    np.testing.assert_array_equal(alone.height, pooled.height)
    np.testing.assert_array_equal(alone.normal_forces, pooled.normal_forces)


def test_batched_object_edits_equal_mj_setconst(grasp):
    """The per-trial object fields computed as arrays (vmapped JAX, and numpy) equal
    mj_setConst's on copies of the scene model, field by field."""
    import jax
    import jax.numpy as jnp

    from jaxgrasp.sim import object_edits

    scene = grasp[4]
    base = object_edits.ObjectBase.of(scene.model, scene.object_body, scene.load)
    weights = np.array([0.5, 0.8, 1.3])
    cms = np.array([[0.0, 0.0, 0.0], [0.003, -0.002, 0.001], [-0.004, 0.0025, -0.001]])
    batched = jax.vmap(lambda w, c: object_edits.trial_fields(base, w, c, jnp))(
        jnp.asarray(weights), jnp.asarray(cms))
    for i, (weight, cm) in enumerate(zip(weights, cms)):
        reference = simulate.trial_model(scene, weight, cm)
        numpy_fields = object_edits.trial_fields(base, weight, cm)
        for field in object_edits.TRIAL_FIELDS:
            expected = getattr(reference, field)
            for got in (np.asarray(batched[field][i]), numpy_fields[field]):
                np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12,
                                           err_msg=f"{field}, trial {i}")
    assert not np.allclose(batched["dof_invweight0"][0], batched["dof_invweight0"][1])
    # And directly against a scene compiled with trial 1's object.
    compiled = mujoco.MjModel.from_xml_string(simulate.scene_xml(
        HAND_XML, grasp[1], load=float(weights[1]), cm_offset=tuple(cms[1])))
    for field in object_edits.TRIAL_FIELDS:
        np.testing.assert_allclose(np.asarray(batched[field][1]), getattr(compiled, field),
                                   rtol=1e-9, atol=1e-12, err_msg=field)


def test_trial_edits_equal_a_scene_compiled_with_them(grasp):
    _, obj, q, _, scene = grasp
    offset, cm, weight = np.array([0.001, 0.0, -0.002]), np.array([0.002, 0.0, -0.001]), 0.7
    compiled = mujoco.MjModel.from_xml_string(simulate.scene_xml(
        HAND_XML, obj, load=weight, cm_offset=tuple(cm), object_offset=tuple(offset)))
    body = compiled.body("object")
    edited = simulate.trial_model(scene, weight, cm)
    assert body.mass[0] == pytest.approx(0.7 / simulate.GRAVITY)
    for field in object_edits.TRIAL_FIELDS:  # mass, inertia, CM and the derived constants
        np.testing.assert_allclose(getattr(edited, field), getattr(compiled, field), rtol=1e-9,
                                   atol=1e-12, err_msg=field)
    np.testing.assert_allclose(body.pos, offset, atol=1e-12)
    nominal = scene.model.qpos0[scene.object_qpos:scene.object_qpos + 3]
    np.testing.assert_allclose(compiled.qpos0[scene.object_qpos:scene.object_qpos + 3],
                               nominal + offset, atol=1e-12)


def test_trials_repeat_with_the_seed(grasp):
    _, _, q, planned, scene = grasp
    first = simulate.draw_trials(q, q + planned.offset, 4, seed=7)
    again = simulate.draw_trials(q, q + planned.offset, 4, seed=7)
    other = simulate.draw_trials(q, q + planned.offset, 4, seed=8)
    np.testing.assert_array_equal(first.object_offset, again.object_offset)
    assert not np.array_equal(first.object_offset[1:], other.object_offset[1:])
    assert np.all(first.object_offset[0] == 0) and first.weight[0] == 1.0  # trial 0 unperturbed
    assert np.all(np.hypot(first.object_offset[:, 0], first.object_offset[:, 2]) <= 0.003)
    assert np.all((first.weight >= 0.5) & (first.weight <= 1.0))
    a = simulate.simulate(scene, first.take([0, 1]), SHORT, engine="c")
    b = simulate.simulate(scene, again.take([0, 1]), SHORT, engine="c")
    np.testing.assert_array_equal(a.height, b.height)


@pytest.mark.parametrize("height, tilt, group", [
    ([0.0, 0.01, 0.029], 1.0, "A"), ([0.0, 0.02, 0.029], 9.0, "B"), ([0.0, 0.02, 0.01], 1.0, "B"),
    ([0.0, 0.02, 0.001], 1.0, "C"), ([0.0, 0.001, 0.002], 0.0, "D")])
def test_classify(height, tilt, group):
    assert simulate.classify(np.array(height), tilt, 0.03) == group


def test_bad_trial_inputs_name_the_field(grasp):
    _, _, q, _, _ = grasp
    good = dict(q=q[None], q_desired=q[None], object_offset=np.zeros((1, 3)), weight=np.ones(1),
                cm_offset=np.zeros((1, 3)))
    for field, value, message in (("q_desired", np.zeros((1, 3)), "q_desired: expected shape"),
                                  ("object_offset", np.array([[0.0, 0.001, 0.0]]), "table plane"),
                                  ("weight", np.zeros(1), "weight: expected positive"),
                                  ("cm_offset", np.full((1, 3), np.nan), "cm_offset: expected "
                                   "finite")):
        with pytest.raises(ValueError, match=message):
            simulate.TrialInputs(**{**good, field: value})
    with pytest.raises(ValueError, match="model"):
        simulate.scene_xml(HAND_XML, table2.cylinder(), model="rigid")
    with pytest.raises(ValueError, match="engine"):
        simulate.simulate(grasp[4], simulate.TrialInputs(**good), engine="bullet")


def test_simulate_command_writes_counts_and_chart(tmp_path, capsys):
    from jaxgrasp.cli import main

    assert main(["simulate", "--keyframe", "table2", "--model", "fpc", "--trials", "3",
                 "--engine", "c", "--scales", "2", "--quiet", "--out", str(tmp_path)]) == 0
    record = json.loads((tmp_path / "fig7.json").read_text())
    settings = record["models"]["fpc"]["settings"]
    assert [s["inputs"].split(" (")[0] for s in settings][:2] == ["proposed", "conventional"]
    assert len(settings) == 4  # proposed, conventional, matched strength, x 2
    for s in settings:
        assert sum(s["counts"][g] for g in "ABCD") + s["counts"]["unstable"] == 3
        assert [t["group"] for t in s["trials"]].count("A") == s["counts"]["A"]
    assert settings[0]["trials"][0]["group"] == "A"   # unperturbed proposed inputs hold
    assert settings[1]["trials"][0]["group"] == "D"   # conventional: on the friction limit
    assert (tmp_path / "fig7.png").read_bytes()[:4] == b"\x89PNG"
    assert "proposed (29)" in capsys.readouterr().out
    assert main(["simulate", "--keyframe", "table2", "--trials", "0", "--out", str(tmp_path)]) == 2
    assert "--trials: expected a positive integer" in capsys.readouterr().err
    assert main(["simulate", "--hand", "shadow", "--q", "0", "--out", str(tmp_path)]) == 2
    assert "--hand" in capsys.readouterr().err


def test_mjx_runner_cache_is_bounded(monkeypatch):
    """Compiled MJX runners are kept per scene, at most RUNNER_CACHE_SIZE, oldest out first."""
    monkeypatch.setattr(mjx_trials, "_RUNNERS", {})
    monkeypatch.setattr(mjx_trials, "_put", lambda scene, backend: None)
    monkeypatch.setattr(mjx_trials.object_edits.ObjectBase, "of", lambda *a: None)
    scenes = [simulate.Scene(*([None] * 14)) for _ in range(mjx_trials.RUNNER_CACHE_SIZE + 3)]
    backend = mjx_trials.Backend()
    runners = [mjx_trials.runner(scene, simulate.Schedule(), backend, 4) for scene in scenes]
    assert len(mjx_trials._RUNNERS) == mjx_trials.RUNNER_CACHE_SIZE
    assert mjx_trials.runner(scenes[-1], simulate.Schedule(), backend, 4) is runners[-1]
    assert mjx_trials.runner(scenes[-1], simulate.Schedule(), backend, 8) is not runners[-1]
    kept = {key[0] for key in mjx_trials._RUNNERS}
    assert id(scenes[0]) not in kept and id(scenes[-1]) in kept


class _Device:
    def __init__(self, platform, free=None):
        self.platform, self.free = platform, free

    def memory_stats(self):
        return {"bytes_limit": self.free, "bytes_in_use": 0}


@pytest.mark.parametrize("n, device, expected", [
    (1, _Device("cpu"), 1), (3, _Device("cpu"), 4), (100, _Device("cpu"), 64),
    (100, _Device("gpu", 80 << 30), 128), (10 ** 6, _Device("gpu", 80 << 30), 8192),
    (10 ** 6, _Device("gpu", 1 << 30), 128)])
def test_chunk_size_from_the_device(n, device, expected):
    """Chunks: a power of two, at most the trials' next power of two; on a GPU a
    quarter of the free memory at 2 MB a trial, capped; on a CPU 64."""
    assert mjx_trials.default_chunk_size(n, device) == expected


def test_engine_choice_and_backends():
    assert simulate.choose_engine("auto") == "c"  # the suite runs on a CPU
    assert simulate.choose_engine("mjx-warp") == "mjx-warp"
    with pytest.raises(ValueError, match="engine: expected one of"):
        simulate.choose_engine("bullet")
    with pytest.raises(ValueError, match="precision: MuJoCo Warp is single precision"):
        mjx_trials.Backend("warp", "float64")
    with pytest.raises(ValueError, match="impl: expected one of"):
        mjx_trials.Backend("cuda")


def test_plans_for_many_postures_equal_one_at_a_time(grasp):
    """plan_many (one batched solve) gives each posture the plan of `plan`."""
    hand, obj, q, _, _ = grasp
    rng = np.random.default_rng(5)
    postures = np.stack([q, q + rng.normal(0, 0.01, q.shape), q + rng.normal(0, 0.2, q.shape)])
    settings = {"model": "fpc", "load": 1.0}
    many = plans.plan_many(hand, obj, postures, (0, 1, 2), settings, "uncertain")
    assert len(many) == 3 and many[0].status.label == "graspable"
    for posture, got in zip(postures, many):
        one = plans.plan(hand, obj, posture, (0, 1, 2), settings, "uncertain")
        assert got.status == one.status
        if one.offset is None:
            assert got.offset is None and got.rho is None
        else:
            assert got.rho == pytest.approx(one.rho, rel=1e-9)
            np.testing.assert_allclose(got.offset, one.offset, rtol=1e-7, atol=1e-12)
            np.testing.assert_allclose(got.normal, one.normal, rtol=1e-7, atol=1e-12)


def test_mujoco_warp_agrees_with_the_c_engine(grasp):
    """MuJoCo Warp through MJX (where warp-lang is installed: `pip install
    .[warp]`): the C engine's groups and heights on the same trials, and each
    trial's own fingertip forces (its contacts picked out of the call's list)."""
    pytest.importorskip("warp")
    _, _, q, planned, scene = grasp
    inputs = _three_trials(q, planned)
    c = simulate.simulate(scene, inputs, SHORT, engine="c")
    warp = simulate.simulate(scene, inputs, SHORT, engine="mjx-warp", chunk_size=4)
    assert (warp.engine, warp.precision) == ("mjx-warp", "float32")
    assert warp.group == c.group
    np.testing.assert_allclose(warp.height, c.height, atol=3e-4)
    np.testing.assert_allclose(warp.normal_forces, c.normal_forces, rtol=0.1, atol=0.02)
    assert np.all(warp.normal_forces[1] < 0.05)  # no squeeze, no force: not another trial's
