"""Experiment configs: TOML or YAML files whose fields are a command's options.

A config holds a flat table of one command's options, named as on the command
line with '-' or '_' (`cm-points` or `cm_points`), plus an optional
`command = "fig6"` that must match the command it is given to:

    # configs/fig6.toml
    command = "fig6"
    p_max = [0, 1, 2, 3]     # or "0,1,2,3", as on the command line
    cm_points = 201

Every option of `jaxgrasp fig6`, `candidates`, `rank` and `search` has its field (except
--config itself); options given on the command line override the file. Fields
are checked against the command's options: an unknown field, a value of the
wrong type or not among the choices fails with the file, the field and what
was expected (`ConfigError`, exit status 2). Values that need more than a type
check (a positive load, three numbers for a box...) are checked by the command
and their errors also name the file and field.

The resolved options (file, command line and defaults together) are saved with
the results as config.toml (`dumps_toml`) and hashed into the sweep manifest.
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path


class ConfigError(ValueError):
    """A config file that cannot be used; the message names the file and the field."""


# Options that steer a run but do not change its results: not hashed.
RUN_CONTROL = ("config", "quiet", "restart", "out")


def read(path) -> dict:
    """The table of a .toml, .yaml or .yml file (ConfigError naming the file otherwise)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: no such file")
    text = path.read_text()
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix in (".yaml", ".yml"):
            import yaml
            data = yaml.safe_load(text)
        else:
            raise ConfigError(f"{path}: expected a .toml, .yaml or .yml file")
    except (tomllib.TOMLDecodeError, ValueError) as e:
        if isinstance(e, ConfigError):
            raise
        raise ConfigError(f"{path}: not valid {path.suffix[1:].upper()}: {e}") from None
    except Exception as e:  # yaml.YAMLError
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a table of options at the top level, "
                          f"got {type(data).__name__}")
    return data


class OptionParser(argparse.ArgumentParser):
    """An ArgumentParser that keeps the actions its add_argument returned
    (`actions`, in order), so that configs can be checked against a command's
    options without argparse's private attributes. Subparsers made by
    add_subparsers().add_parser are OptionParsers too."""

    def __init__(self, *args, **kwargs):
        self.actions: list[argparse.Action] = []
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs) -> argparse.Action:
        action = super().add_argument(*args, **kwargs)
        self.actions.append(action)
        return action


def options(parser: OptionParser) -> dict:
    """dest -> argparse action for every option of a (sub)command that a config may set."""
    return {a.dest: a for a in parser.actions
            if a.option_strings and a.dest not in ("help", "config")}


def _is_flag(action: argparse.Action) -> bool:
    """A store_true option: it takes no value and stores True."""
    return action.nargs == 0 and action.const is True


def _expect(action) -> str:
    if _is_flag(action):
        return "true or false"
    if action.type is int:
        return "an integer"
    if action.type is float:
        return "a number"
    return "a string (or a list, joined with commas)"


def convert(action, value, where: str):
    """The option value a config field holds, type-checked as argparse would."""
    def fail(got=None):
        got = value if got is None else got
        raise ConfigError(f"{where}: expected {_expect(action)}, got {json.dumps(got, default=str)}")

    if _is_flag(action):
        if not isinstance(value, bool):
            fail()
        out = value
    elif action.type is int:
        if isinstance(value, bool) or not isinstance(value, int):
            fail()
        out = value
    elif action.type is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail()
        out = float(value)
    elif isinstance(value, list):
        if not value or not all(isinstance(v, (int, float, str)) and not isinstance(v, bool)
                                for v in value):
            fail()
        out = ",".join(str(v) for v in value)
    elif isinstance(value, (str, int, float)) and not isinstance(value, bool):
        out = str(value)
    else:
        fail()
    if action.choices is not None and out not in action.choices:
        raise ConfigError(f"{where}: expected one of {sorted(action.choices)}, got {json.dumps(out)}")
    return out


def given_on_command_line(parser: OptionParser, argv: list) -> set:
    """dests of the options that appear in argv (the parser has allow_abbrev=False)."""
    strings = {s: a.dest for a in parser.actions for s in a.option_strings}
    out = set()
    for token in argv:
        name = token.split("=", 1)[0]
        if name in strings:
            out.add(strings[name])
    return out


def apply(parser, args: argparse.Namespace, argv: list, command: str) -> argparse.Namespace:
    """Fill args from the file named by args.config; command-line options win.

    Records where each value came from in args._source (dest -> label used in
    error messages: '--cm-box' or 'configs/x.toml: cm_box')."""
    sources = {dest: "--" + dest.replace("_", "-") for dest in options(parser)}
    if getattr(args, "config", None):
        path = args.config
        data = read(path)
        known = options(parser)
        explicit = given_on_command_line(parser, argv)
        file_command = data.pop("command", command)
        if file_command != command:
            raise ConfigError(f"{path}: command: this config is for {file_command!r}, "
                              f"not {command!r}")
        for key, value in data.items():
            dest = str(key).replace("-", "_")
            where = f"{path}: {key}"
            if dest not in known:
                raise ConfigError(f"{where}: unknown field; {command!r} takes "
                                  f"{', '.join(sorted(known))}")
            converted = convert(known[dest], value, where)
            if dest not in explicit:
                setattr(args, dest, converted)
                sources[dest] = where
    args._source = sources
    return args


def label(args, dest: str) -> str:
    """How to name an option in an error: its flag, or the config file and field."""
    return getattr(args, "_source", {}).get(dest, "--" + dest.replace("_", "-"))


def resolved(parser, args, command: str) -> dict:
    """Every option's value (the saved config), run-control options left out."""
    out = {"command": command}
    for dest in options(parser):
        if dest not in RUN_CONTROL:
            out[dest] = getattr(args, dest)
    return out


def dumps_toml(config: dict) -> str:
    """A flat table of strings, numbers, booleans (None left out) as TOML."""
    lines = ["# resolved options of this run (jaxgrasp); rerun with --config this file"]
    for key, value in config.items():
        if value is None:
            continue
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (int, float)):
            text = repr(value)
        else:
            text = json.dumps(str(value))
        lines.append(f"{key} = {text}")
    return "\n".join(lines) + "\n"
