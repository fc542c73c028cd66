"""Experiment configs: every option has a field, errors name the file and field,
the command line wins, and the saved config reproduces the run."""

import argparse
import json

import pytest

from jaxgrasp.cli import build_parser, main
from jaxgrasp.io import config


def subparser(command):
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[command]


def parse(command, argv, tmp_path=None, text=None, suffix=".toml"):
    args_argv = [command, *argv]
    if text is not None:
        path = tmp_path / f"c{suffix}"
        path.write_text(text)
        args_argv += ["--config", str(path)]
    args = build_parser().parse_args(args_argv)
    return config.apply(args.parser, args, args_argv, command)


@pytest.mark.parametrize("command", ["fig6", "candidates", "rank", "search"])
def test_every_option_has_a_config_field(command, tmp_path):
    p = subparser(command)
    fields = config.options(p)
    flags = {a.dest for a in p._actions if a.option_strings and a.dest != "help"}
    assert set(fields) == flags - {"config"}
    # Set every field to a value other than its default; each arrives in args.
    values = {}
    for dest, action in fields.items():
        if isinstance(action, argparse._StoreTrueAction):
            values[dest] = True
        elif action.type is int:
            values[dest] = (action.default or 0) + 7
        elif action.type is float:
            values[dest] = (action.default or 0.0) + 0.5
        elif action.choices:
            values[dest] = sorted(c for c in action.choices if c != action.default)[0]
        else:
            values[dest] = f"value-of-{dest}"
    text = "\n".join(f"{k} = {json.dumps(v)}" for k, v in values.items())
    args = parse(command, [], tmp_path, text)
    for dest, value in values.items():
        assert getattr(args, dest) == value, dest


def test_yaml_lists_and_dashed_names(tmp_path):
    args = parse("fig6", [], tmp_path, "command: fig6\np-max: [0, 2.5]\ncm_points: 5\n", ".yaml")
    assert args.p_max == "0,2.5" and args.cm_points == 5
    assert config.label(args, "cm_points").endswith("c.yaml: cm_points")
    assert config.label(args, "cm_max") == "--cm-max"


def test_command_line_overrides_the_file(tmp_path):
    args = parse("fig6", ["--cm-points", "9"], tmp_path, "cm_points = 5\ncm_max = 4.0\n")
    assert args.cm_points == 9 and args.cm_max == 4.0
    assert config.label(args, "cm_points") == "--cm-points"


@pytest.mark.parametrize("text, message", [
    ("cm_pionts = 5", "c.toml: cm_pionts: unknown field; 'fig6' takes"),
    ("cm_points = 2.5", "c.toml: cm_points: expected an integer, got 2.5"),
    ("cm_points = true", "c.toml: cm_points: expected an integer, got true"),
    ("cm_max = \"big\"", "c.toml: cm_max: expected a number, got \"big\""),
    ("quiet = 1", "c.toml: quiet: expected true or false, got 1"),
    ("p_max = [true]", "c.toml: p_max: expected a string"),
    ("command = \"rank\"", "c.toml: command: this config is for 'rank', not 'fig6'"),
    ("cm_points = [", "c.toml: not valid TOML"),
])
def test_bad_fields_are_named(tmp_path, text, message):
    with pytest.raises(config.ConfigError) as caught:
        parse("fig6", [], tmp_path, text)
    assert message in str(caught.value)


def test_bad_choice_and_value_checks_name_the_field(tmp_path, capsys):
    path = tmp_path / "r.toml"
    path.write_text('model = "hard"\n')
    assert main(["rank", "--out", str(tmp_path), "--config", str(path)]) == 2
    assert f"{path}: model: expected one of ['fpc', 'soft'], got \"hard\"" in capsys.readouterr().err
    path.write_text("cm_points = 1\n")
    assert main(["fig6", "--out", str(tmp_path), "--config", str(path)]) == 2
    assert f"{path}: cm_points: expected an integer >= 2" in capsys.readouterr().err
    path.write_text('cm_box = "0,0"\n')
    assert main(["rank", "--out", str(tmp_path), "--config", str(path)]) == 2
    assert f"{path}: cm_box: expected 3 numbers, got 2" in capsys.readouterr().err
    assert main(["fig6", "--config", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml: no such file" in capsys.readouterr().err
    path.write_text('formulation = "conventional"\n')
    assert main(["search", "--out", str(tmp_path), "--config", str(path)]) == 2
    assert f"{path}: formulation: search works on LP (29)" in capsys.readouterr().err


def test_saved_config_reproduces_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    text = 'p_max = [0, 3]\ncm_max = 10.0\ncm_points = 3\nchunk_size = 6\n'
    (tmp_path / "fig6.toml").write_text(text)
    assert main(["fig6", "--config", str(tmp_path / "fig6.toml"), "--out", str(out)]) == 0
    saved = out / "config.toml"
    import tomllib
    resolved = tomllib.loads(saved.read_text())
    assert resolved["p_max"] == "0,3" and resolved["cm_points"] == 3 and resolved["solver"] == "auto"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"] == resolved
    first = (out / "points.jsonl").read_text()
    capsys.readouterr()
    # The saved config is the same run: it resumes (nothing recomputed) with equal results.
    assert main(["fig6", "--config", str(saved), "--out", str(out)]) == 0
    assert "2 of 2 chunks were already done" in capsys.readouterr().err
    assert (out / "points.jsonl").read_text() == first


def test_dumps_toml_round_trips():
    import tomllib

    data = {"command": "rank", "n": 3, "load": 1e-05, "quiet": False, "object": 'a "b"',
            "skip": None, "inf": float("inf")}
    back = tomllib.loads(config.dumps_toml(data))
    assert back == {k: v for k, v in data.items() if v is not None}
