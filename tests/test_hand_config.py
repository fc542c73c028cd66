"""Hands without edits: hand descriptions (TOML / YAML mappings) for a URDF hand
written here and for the Shadow hand, against MuJoCo's C kinematics."""

import textwrap

import jax
import mujoco
import numpy as np
import pytest

from jaxgrasp.robot import hand as hand_lib
from jaxgrasp.robot import hand_config

KINEMATICS_TOL = 1e-9
TIP_RADIUS = 0.008
EFFORTS = {"thumb_j1": 0.6, "thumb_j2": 0.4, "index_j1": 0.5, "index_j2": 0.3,
           "middle_j1": 0.55, "middle_j2": 0.35}


def segment_urdf(link, parent, joint, origin, axis, limits, mass, radius, length):
    """A cylindrical link and the revolute joint that carries it."""
    lower, upper, effort = limits
    return textwrap.dedent(f"""
      <link name="{link}">
        <inertial><mass value="{mass}"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial>
        <collision><origin xyz="0 0 {length / 2}"/><geometry><cylinder radius="{radius}" length="{length}"/></geometry></collision>
      </link>
      <joint name="{joint}" type="revolute">
        <parent link="{parent}"/><child link="{link}"/>
        <origin xyz="{origin}" rpy="0 0 0"/><axis xyz="{axis}"/>
        <limit lower="{lower}" upper="{upper}" effort="{effort}" velocity="3"/>
      </joint>""")


def finger_urdf(name, origin, axis="0 1 0"):
    """Two revolute joints and a fixed tip link of one finger."""
    return (segment_urdf(f"{name}_proximal", "palm", f"{name}_j1", origin, axis,
                         (-0.5, 1.5, EFFORTS[name + "_j1"]), 0.02, 0.007, 0.04)
            + segment_urdf(f"{name}_distal", f"{name}_proximal", f"{name}_j2", "0 0 0.04", axis,
                           (0, 1.6, EFFORTS[name + "_j2"]), 0.01, 0.006, 0.03)
            + textwrap.dedent(f"""
      <link name="{name}_tip">
        <collision><geometry><sphere radius="{TIP_RADIUS}"/></geometry></collision>
      </link>
      <joint name="{name}_tip_joint" type="fixed">
        <parent link="{name}_distal"/><child link="{name}_tip"/><origin xyz="0 0 0.03"/>
      </joint>"""))


URDF = (
    '<?xml version="1.0"?>\n<robot name="three_finger">\n'
    '  <link name="palm"><inertial><mass value="0.2"/>'
    '<inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>'
    '<collision><geometry><box size="0.08 0.06 0.02"/></geometry></collision></link>'
    + finger_urdf("thumb", "-0.03 0 0.01", axis="1 0 0")
    + finger_urdf("index", "0.02 0.02 0.01")
    + finger_urdf("middle", "0.02 -0.02 0.01")
    + "\n</robot>\n")

DESCRIPTION = """
model = "three_finger.urdf"
name = "three_finger"

[fingertips.thumb]
link = "thumb_tip"
radius = 0.008

[fingertips.index]
link = "index_distal"
radius = 0.008
pos = [0.0, 0.0, 0.03]

[fingertips.middle]
link = "middle_tip"
radius = 0.008

[stiffness]
index_j1 = 2.0
"""


@pytest.fixture(scope="module")
def urdf_hand(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hand")
    (folder / "three_finger.urdf").write_text(URDF)
    (folder / "three_finger.toml").write_text(DESCRIPTION)
    return folder, hand_lib.load_hand(str(folder / "three_finger.toml"))


def c_tip_positions(model, q, bodies, centres):
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    return np.stack([data.xpos[b] + data.xmat[b].reshape(3, 3) @ c for b, c in zip(bodies, centres)])


def test_urdf_hand_kinematics_match_the_c_engine(urdf_hand):
    folder, hand = urdf_hand
    assert hand.name == "three_finger"
    assert hand.finger_names == ("thumb", "index", "middle")
    assert hand.joint_names == tuple(EFFORTS)
    # Independent: the URDF compiled by MuJoCo's C library, the tip spheres'
    # centres as the URDF places them (the tip links' origins).
    model = mujoco.MjModel.from_xml_path(str(folder / "three_finger.urdf"))
    rng = np.random.default_rng(0)
    qs = rng.uniform(np.asarray(hand.q_lower), np.asarray(hand.q_upper), (8, hand.num_joints))
    mine = jax.jit(jax.vmap(lambda q: hand_lib.tip_centers(hand, q)))(qs)
    for q, tips in zip(qs, np.asarray(mine)):
        data = mujoco.MjData(model)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        # MuJoCo fuses the fixed tip links into the distal links: their centres
        # are 3 cm along each distal link's z.
        expected = np.stack([data.xpos[model.body(f"{f}_distal").id]
                             + data.xmat[model.body(f"{f}_distal").id].reshape(3, 3) @ [0, 0, 0.03]
                             for f in ("thumb", "index", "middle")])
        np.testing.assert_allclose(tips, expected, atol=KINEMATICS_TOL)
    np.testing.assert_allclose(np.asarray(hand.tip_radius), TIP_RADIUS)


def test_urdf_limits_come_from_the_urdf_and_the_description(urdf_hand):
    _, hand = urdf_hand
    np.testing.assert_allclose(np.asarray(hand.tau_max), list(EFFORTS.values()))
    np.testing.assert_allclose(np.asarray(hand.q_lower), [-0.5, 0.0] * 3)
    np.testing.assert_allclose(np.asarray(hand.q_upper), [1.5, 1.6] * 3)
    assert float(hand.stiffness[hand.joint_names.index("index_j1")]) == 2.0
    chains = {f: [hand.joint_names[k] for k in c]
              for f, c in zip(hand.finger_names, hand.finger_chains)}
    assert chains == {f: [f"{f}_j1", f"{f}_j2"] for f in ("thumb", "index", "middle")}


def test_mapping_by_keyword_and_yaml_equal_the_toml(urdf_hand, tmp_path):
    folder, hand = urdf_hand
    mapping = {f: {"link": f"{f}_tip", "radius": TIP_RADIUS} for f in ("thumb", "index", "middle")}
    by_keyword = hand_lib.load_hand(str(folder / "three_finger.urdf"), fingertips=mapping,
                                    stiffness={"index_j1": 2.0})
    (folder / "three_finger.yaml").write_text(
        "model: three_finger.urdf\nfingertips:\n" + "".join(
            f"  {f}:\n    link: {f}_tip\n    radius: {TIP_RADIUS}\n"
            for f in ("thumb", "index", "middle")) + "stiffness:\n  index_j1: 2.0\n")
    from_yaml = hand_lib.load_hand(str(folder / "three_finger.yaml"))
    q = 0.5 * (np.asarray(hand.q_lower) + np.asarray(hand.q_upper))
    for other in (by_keyword, from_yaml):
        # The description names index_distal with the tip's offset, the others
        # index_tip: the same sphere.
        np.testing.assert_allclose(np.asarray(hand_lib.tip_centers(other, q)),
                                   np.asarray(hand_lib.tip_centers(hand, q)), atol=1e-15)
        np.testing.assert_array_equal(np.asarray(other.tau_max), np.asarray(hand.tau_max))
        np.testing.assert_array_equal(np.asarray(other.stiffness), np.asarray(hand.stiffness))


def test_shadow_hand_is_a_mapping_of_the_unedited_wheel_model():
    hand = hand_lib.load_hand("shadow")
    config = hand_lib.REGISTRY["shadow"]()
    assert [t.name for t in config.fingertips] == [f"rh_{f}distal" for f in hand.finger_names]
    # No markers were added: the model compiles to the wheel's own model.
    wheel = mujoco.MjModel.from_xml_path(str(config.model))
    assert (hand.mj.nsite, hand.mj.ngeom, hand.mj.nbody) == (wheel.nsite, wheel.ngeom, wheel.nbody)
    # The keyword form of the same mapping gives the same fingertips (the fit
    # itself is checked against the C engine's meshes in test_hand.py).
    mapping = {f: {"body": f"rh_{f}distal"} for f in hand.finger_names}
    again = hand_lib.load_hand(str(config.model), fingertips=mapping)
    np.testing.assert_allclose(np.asarray(again.tip_center), np.asarray(hand.tip_center))
    np.testing.assert_allclose(np.asarray(again.tip_radius), np.asarray(hand.tip_radius))
    qs = np.random.default_rng(2).uniform(np.asarray(hand.q_lower), np.asarray(hand.q_upper),
                                          (3, hand.num_joints))
    for q in qs:
        expected = c_tip_positions(wheel, q, hand.tip_body, np.asarray(hand.tip_center))
        np.testing.assert_allclose(np.asarray(hand_lib.tip_centers(hand, q)), expected,
                                   atol=KINEMATICS_TOL)


@pytest.mark.parametrize("text, field", [
    ('model = "three_finger.urdf"\n', "fingertips"),
    ('model = "missing.urdf"\n[fingertips.a]\nlink = "x"\n', "model"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "nope"\nradius = 0.01\n',
     "fingertips.a.link"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "thumb_tip"\npos = [0, 0, 0]\n',
     "fingertips.a.pos"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "thumb_tip"\nradius = 0.01\n'
     'fit_depth = 0.01\n', "fingertips.a.fit_depth"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "thumb_tip"\nradius = -1\n',
     "fingertips.a.radius"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "thumb_tip"\nsite = "s"\n',
     "fingertips.a"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "thumb_tip"\nsize = 1\n',
     "fingertips.a.size"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "thumb_tip"\nradius = 0.01\n'
     'pos = [0, 0]\n', "fingertips.a.pos"),
    ('model = "three_finger.urdf"\nfingers = 3\n[fingertips.a]\nlink = "thumb_tip"\n', "fingers"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "thumb_tip"\nradius = 0.01\n'
     '[tau_max]\nnope = 1.0\n', "tau_max.nope"),
    ('model = "three_finger.urdf"\n[fingertips.a]\nlink = "thumb_tip"\nradius = 0.01\n'
     '[tau_max]\nthumb_j1 = "strong"\n', "tau_max.thumb_j1"),
    ("model = [", "hand"),
])
def test_bad_descriptions_name_the_field(urdf_hand, text, field):
    folder, _ = urdf_hand
    path = folder / "bad.toml"
    path.write_text(text)
    with pytest.raises(hand_lib.HandError) as error:
        hand_lib.load_hand(str(path))
    assert error.value.field in (f"bad.toml: {field}", field), str(error.value)


def test_a_body_without_a_collision_mesh_cannot_be_fitted(urdf_hand):
    folder, _ = urdf_hand
    with pytest.raises(hand_lib.HandError, match="no collision mesh"):
        hand_lib.load_hand(str(folder / "three_finger.urdf"),
                           fingertips={"a": {"link": "thumb_distal"}})


def test_fingertip_spec_reads_sites_and_links():
    tip = hand_config.fingertip("a", {"link": "l", "radius": 0.01, "pos": [0, 0, 0.02]})
    assert (tip.element, tip.name, tip.radius, tip.pos) == ("body", "l", 0.01, (0.0, 0.0, 0.02))
    with pytest.raises(hand_config.HandConfigError, match="fingertips.a.pos"):
        hand_config.fingertip("a", {"site": "s", "pos": [0, 0, 0]})
    assert hand_config.fingertip("a", {"link": "l"}).key == "link"


def test_a_capsule_site_given_a_radius_keeps_its_distal_end(tmp_path):
    """The capsule's contact end (+half-length along its z), the radius replaced."""
    model = tmp_path / "capsule.xml"
    model.write_text('<mujoco><worldbody><body name="b"><joint name="j" type="hinge"/>'
                     '<geom size="0.01"/><site name="tip" type="capsule" size="0.006 0.02" '
                     'pos="0 0 0.05"/></body></worldbody></mujoco>')
    hand = hand_lib.load_hand(str(model), tau_max={"j": 1.0},
                              fingertips={"a": {"site": "tip", "radius": 0.008}})
    np.testing.assert_allclose(np.asarray(hand.tip_center)[0], [0, 0, 0.07], atol=1e-12)
    assert float(hand.tip_radius[0]) == 0.008
    own = hand_lib.load_hand(str(model), tau_max={"j": 1.0}, fingertips={"a": {"site": "tip"}})
    np.testing.assert_allclose(np.asarray(own.tip_center)[0], [0, 0, 0.07], atol=1e-12)
    assert float(own.tip_radius[0]) == pytest.approx(0.006)


def test_hands_command_lists_what_each_hand_provides(urdf_hand, capsys):
    from jaxgrasp.cli import main

    folder, hand = urdf_hand
    assert main(["hands", "--json", "kanazawa_standin", str(folder / "three_finger.toml")]) == 0
    import json
    rows = json.loads(capsys.readouterr().out)
    standin = hand_lib.load_hand("kanazawa_standin")
    assert rows[0]["name"] == "kanazawa_standin" and rows[0]["simulation_scenes"] is True
    assert list(rows[0]["fingers"]) == list(standin.finger_names)
    assert rows[0]["fingertips"] == "markers in the model"
    assert rows[1]["name"] == "three_finger" and rows[1]["fingertips"] == "mapping"
    assert rows[1]["simulation_scenes"] is False  # a URDF: scenes need MJCF
    assert rows[1]["tau_max_N_m"] == pytest.approx(list(EFFORTS.values()))
    assert main(["hands", str(folder / "missing.toml")]) == 2
    assert "missing.toml" in capsys.readouterr().err
