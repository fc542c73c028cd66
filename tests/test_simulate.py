"""Simulated trials (MuJoCo C): ample internal force holds (A), none drops (D), the
unperturbed forces are the planned ones, and trials repeat exactly with a seed."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp import contacts, simulate, table2
from jaxgrasp.solve import solve

HAND_XML = (Path(__file__).resolve().parent.parent / "configs" / "hands" /
            "kanazawa_standin.xml").read_text()
TIPS = ("thumb_distal", "index_distal", "middle_distal")


@pytest.fixture(scope="module")
def grasp():
    hand, obj = table2.standin_hand(), table2.cylinder()
    q = np.asarray(hand.mj.key("table2").qpos)
    touch = contacts.posture_contacts(hand, jnp.asarray(q), obj, (0, 1, 2), "fpc")
    solution = solve(contacts.grasp_problem(touch.contacts, hand, load=1.0))
    normal = np.sum(np.asarray(solution.readout.internal_wrenches)[:, :3]
                    * np.asarray(touch.contacts.normal), axis=1)
    return hand, obj, q, np.asarray(solution.readout.desired_posture_offset), normal


def test_proposed_inputs_lift_with_the_planned_forces(grasp):
    hand, obj, q, offset, normal = grasp
    trial = simulate.run_trial(simulate.scene_xml(HAND_XML, obj), hand.joint_names, q, q + offset,
                               fingertip_bodies=TIPS)
    assert trial.group == "A"
    assert trial.height[-1] > 0.9 * simulate.Schedule().lift_m and trial.tilt_deg < 5.0
    simulated = np.array([trial.hold_normal_forces[t] for t in TIPS])
    np.testing.assert_allclose(simulated, normal, rtol=0.10)  # within 10 % of (29)'s plan


def test_no_internal_force_never_lifts(grasp):
    hand, obj, q, _, _ = grasp
    trial = simulate.run_trial(simulate.scene_xml(HAND_XML, obj), hand.joint_names, q, q)
    assert trial.group == "D" and abs(trial.height[-1]) < 1e-3


def test_trials_repeat_with_the_seed(grasp):
    hand, obj, q, offset, _ = grasp
    first = simulate.run_trials(HAND_XML, obj, hand.joint_names, q, q + offset, 3, seed=7)
    again = simulate.run_trials(HAND_XML, obj, hand.joint_names, q, q + offset, 3, seed=7)
    assert first == again
    other = simulate.run_trials(HAND_XML, obj, hand.joint_names, q, q + offset, 3, seed=8)
    assert first[1]["object_offset_m"] != other[1]["object_offset_m"]
    assert first[0]["object_offset_m"] == [0.0, 0.0, 0.0]  # trial 0 is unperturbed
    for row in first[1:]:
        assert np.hypot(row["object_offset_m"][0], row["object_offset_m"][2]) <= 0.003
        assert 0.5 <= row["weight_N"] <= 1.0


@pytest.mark.parametrize("height, tilt, group", [
    ([0.0, 0.01, 0.029], 1.0, "A"), ([0.0, 0.02, 0.029], 9.0, "B"), ([0.0, 0.02, 0.01], 1.0, "B"),
    ([0.0, 0.02, 0.001], 1.0, "C"), ([0.0, 0.001, 0.002], 0.0, "D")])
def test_classify(height, tilt, group):
    assert simulate.classify(np.array(height), tilt, 0.03) == group


def test_scene_mass_cm_and_offset(grasp):
    import mujoco

    _, obj, _, _, _ = grasp
    xml = simulate.scene_xml(HAND_XML, obj, load=0.7, cm_offset=(0.002, 0.0, -0.001),
                             object_offset=(0.001, 0.0, 0.0))
    m = mujoco.MjModel.from_xml_string(xml)
    body = m.body("object")
    assert body.mass[0] == pytest.approx(0.7 / simulate.GRAVITY)
    np.testing.assert_allclose(body.ipos, [0.002, 0.0, -0.001], atol=1e-12)
    np.testing.assert_allclose(body.pos, [0.001, 0.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="model"):
        simulate.scene_xml(HAND_XML, obj, model="rigid")
