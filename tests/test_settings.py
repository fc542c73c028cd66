"""The grasp settings held once (core/settings.py): Table II's values as the
defaults everywhere, one check for the command line, configs and the Python
API, the same limits as case files."""

import inspect

import pytest

from jaxgrasp.core import settings
from jaxgrasp.core.settings import TABLE2, GraspSettings, SettingsError
from jaxgrasp.io import case
from jaxgrasp.paper import table2
from jaxgrasp.robot import contacts


def test_table2_setting_is_the_papers():
    assert (TABLE2.model, TABLE2.formulation, TABLE2.facets, TABLE2.nmu_friction) == (
        "fpc", "uncertain", 8, "equivalent")
    assert (TABLE2.load, TABLE2.mu_s, TABLE2.mu_m) == (1.0, 0.3, 0.1)
    assert TABLE2.p_max_object == TABLE2.p_max_finger == 0.003
    assert TABLE2.gravity == (0.0, -1.0, 0.0) and TABLE2.cm_deviation == (0.0, 0.0, 0.0)
    assert (table2.LOAD, table2.P_MAX, table2.MU_S, table2.MU_M, table2.FACETS) == (
        1.0, 0.003, 0.3, 0.1, 8)


def test_every_default_of_the_api_and_the_cli_is_table2s():
    data = inspect.signature(contacts.grasp_data).parameters
    problem = inspect.signature(contacts.grasp_problem).parameters
    for field in settings.DATA_FIELDS:
        assert data[field].default == getattr(TABLE2, field), field
    for field in settings.STRUCTURE_FIELDS:
        assert problem[field].default == getattr(TABLE2, field), field
    from jaxgrasp.cli import build_parser

    args = build_parser().parse_args(["case", "--keyframe", "table2"])
    from jaxgrasp.cli.common import _problem_settings

    assert _problem_settings(args) == {k: getattr(TABLE2, k) for k in (
        "model", "formulation", "load", "gravity", "cm_deviation", "mu_s", "mu_m",
        "p_max_object", "p_max_finger", "facets")}


def test_checked_spells_each_value_once():
    from jaxgrasp.core.types import ContactModel

    spelled = GraspSettings(model=ContactModel.SOFT, facets=8.0, load=2, gravity=[0, 0, -2],
                            cm_deviation=(0.01, 0, 0.01)).checked()
    assert spelled == GraspSettings(model="soft", facets=8, load=2.0, gravity=(0.0, 0.0, -2.0),
                                    cm_deviation=(0.01, 0.0, 0.01))
    assert isinstance(spelled.facets, int) and isinstance(spelled.load, float)


@pytest.mark.parametrize("change,field,fragment", [
    ({"model": "point"}, "model", "expected one of ['fpc', 'soft']"),
    ({"formulation": "robust"}, "formulation", "expected one of"),
    ({"nmu_friction": "other"}, "nmu_friction", "expected one of"),
    ({"facets": 2}, "facets", "expected an integer from 3 to 64, got 2"),
    ({"facets": 65}, "facets", "expected an integer from 3 to 64, got 65"),
    ({"facets": 8.5}, "facets", "expected an integer from 3 to 64"),
    ({"facets": True}, "facets", "expected an integer"),
    ({"load": 0.0}, "load", "expected a positive number"),
    ({"load": float("nan")}, "load", "expected a positive number"),
    ({"load": 2e6}, "load", "from 1e-06 to 1e+06 (SI units), got 2e+06"),
    ({"mu_s": -1}, "mu_s", "expected a positive number"),
    ({"mu_s": 1e-7}, "mu_s", "from 1e-06 to 1000"),
    ({"p_max_object": -0.001}, "p_max_object", "expected a number >= 0"),
    ({"p_max_finger": 2.0}, "p_max_finger", "from 0 to 1 (SI units)"),
    ({"model": "soft", "mu_m": 0.0}, "mu_m", "expected a positive number"),
    ({"gravity": (0, 0, 0)}, "gravity", "expected a nonzero direction"),
    ({"gravity": (0, 1)}, "gravity", "expected 3 finite numbers"),
    ({"cm_deviation": (20.0, 0, 0)}, "cm_deviation", "of magnitude <= 10"),
])
def test_a_bad_setting_is_refused_naming_its_field(change, field, fragment):
    with pytest.raises(SettingsError) as info:
        GraspSettings(**change).checked()
    assert info.value.field == field and fragment in info.value.message, str(info.value)


def test_fpc_needs_no_mu_m_and_p_max_zero_is_no_uncertainty():
    assert GraspSettings(mu_m=0.0, p_max_object=0.0, p_max_finger=0.0).checked().mu_m == 0.0


def test_unknown_setting_and_api_settings_are_checked():
    with pytest.raises(SettingsError, match="^lod: unknown setting"):
        GraspSettings.from_dict({"lod": 1.0})
    with pytest.raises(ValueError, match="problem_settings: unknown key 'lod'"):
        contacts.split_settings({"lod": 1.0})
    with pytest.raises(ValueError, match="problem_settings: load: expected a positive number"):
        contacts.split_settings({"load": -1.0})
    structure, data = contacts.split_settings({"model": "soft", "load": 2.0})
    assert structure["model"] == "soft" and data["mu_m"] == TABLE2.mu_m


def test_case_files_share_the_limits():
    assert case.RANGES is settings.RANGES and case.MAX_FACETS == settings.MAX_FACETS


def test_cli_names_the_option_of_a_bad_setting(capsys):
    from jaxgrasp.cli import main

    assert main(["case", "--keyframe", "table2", "--cm-box", "20,0,0"]) == 2
    assert "--cm-box: expected 3 finite numbers of magnitude <= 10" in capsys.readouterr().err
