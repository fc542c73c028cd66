"""Hand descriptions: which model file, which bodies are fingertips, what limits.

A hand is any MJCF file, or a URDF file through MuJoCo's own URDF compiler,
described by a small mapping, so that the model file needs no edits. The
mapping comes from a TOML or YAML file, or from keyword arguments of
`hand.load_hand`:

```toml
model = "my_hand.urdf"        # MJCF or URDF; relative to this file
name = "my_hand"              # optional; default: the file's stem

[fingertips.thumb]            # one table per finger, in order
link = "thumb_distal"         # exactly one of body, link (URDF: the same), site, geom
radius = 0.009                # [m]; optional for a body: fitted to its collision mesh
pos = [0.0, 0.0, 0.03]        # [m] the sphere's centre in the body frame (default 0)

[fingertips.index]
site = "index_tip"            # a sphere or capsule site: its own size unless radius is given

[tau_max]                     # optional, [N m] by joint name (else the actuators'
index_j1 = 0.35               # force ranges, or a URDF joint's <limit effort>)

[stiffness]                   # optional, [N m / rad] by joint name
index_j1 = 2.0
```

Fingertip shapes (`FingertipSpec`): a sphere of `radius` at `pos` in the named
body's frame (pos default 0); a site or geom that is a sphere, or a capsule
whose contact surface is its distal hemisphere (the end at +half-length
along its local z), with its own radius, or `radius` (and `pos`) given in
its place; or, for a body with no radius given, a sphere fitted to the
distal `fit_depth` of its collision mesh along the body's +z (how the
Shadow hand's pads are described). Errors name the field: "fingertips.thumb.link", "tau_max.j1".
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

from jaxgrasp.core.errors import FieldError

ELEMENTS = ("body", "link", "site", "geom")
FINGERTIP_KEYS = (*ELEMENTS, "radius", "pos", "fit_depth")
CONFIG_KEYS = ("model", "name", "fingertips", "tau_max", "stiffness")
CONFIG_SUFFIXES = (".toml", ".yaml", ".yml")
DEFAULT_FIT_DEPTH = 0.008  # [m] distal depth of a collision mesh a fitted sphere uses


class HandConfigError(FieldError):
    """A hand description that cannot be used; `field` names the entry."""


@dataclasses.dataclass(frozen=True)
class FingertipSpec:
    """One fingertip: the finger's name, the model element that carries it
    ("body", "site" or "geom"; a URDF link is its body) and that element's
    name; radius [m] and pos (3,) [m] in the body frame where given (None:
    the element's own shape, or a fitted sphere for a body); fit_depth [m]."""

    finger: str
    element: str
    name: str
    radius: float | None = None
    pos: tuple[float, float, float] | None = None
    fit_depth: float = DEFAULT_FIT_DEPTH
    key: str = ""  # the key the mapping used ("link" for a URDF link), for messages


@dataclasses.dataclass(frozen=True)
class HandConfig:
    """A model file and its fingertips and limits (module docstring)."""

    model: Path
    name: str
    fingertips: tuple[FingertipSpec, ...]
    tau_max: dict[str, float] = dataclasses.field(default_factory=dict)
    stiffness: dict[str, float] = dataclasses.field(default_factory=dict)


def _number(field: str, value, positive: bool = True) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if isinstance(value, bool) or not math.isfinite(number) or (positive and number <= 0):
        raise HandConfigError(field, f"expected a {'positive ' if positive else ''}number, "
                              f"got {value!r}")
    return number


def fingertip(finger: str, entry) -> FingertipSpec:
    """A FingertipSpec from one finger's mapping entry (module docstring)."""
    field = f"fingertips.{finger}"
    if not isinstance(entry, dict):
        raise HandConfigError(field, f"expected a table with one of {', '.join(ELEMENTS)}, "
                              f"got {entry!r}")
    unknown = sorted(set(entry) - set(FINGERTIP_KEYS))
    if unknown:
        raise HandConfigError(f"{field}.{unknown[0]}", "unknown key; expected "
                              f"{', '.join(FINGERTIP_KEYS)}")
    named = [key for key in ELEMENTS if key in entry]
    if len(named) != 1:
        raise HandConfigError(field, f"expected exactly one of {', '.join(ELEMENTS)}, "
                              f"got {named or 'none'}")
    element = named[0]
    name = entry[element]
    if not isinstance(name, str) or not name:
        raise HandConfigError(f"{field}.{element}", f"expected a name, got {name!r}")
    radius = None if "radius" not in entry else _number(f"{field}.radius", entry["radius"])
    pos = None
    if "pos" in entry:
        values = entry["pos"]
        if not isinstance(values, (list, tuple)) or len(values) != 3:
            raise HandConfigError(f"{field}.pos", f"expected 3 numbers [m], got {values!r}")
        pos = tuple(_number(f"{field}.pos", v, positive=False) for v in values)
    if pos is not None and radius is None:
        raise HandConfigError(f"{field}.pos", "give pos together with radius (without a "
                              "radius, a body's sphere is fitted and a site or geom keeps "
                              "its own shape and place)")
    if "fit_depth" in entry and (radius is not None or element in ("site", "geom")):
        raise HandConfigError(f"{field}.fit_depth", "only a body or link without a radius is "
                              "fitted; drop fit_depth or radius")
    depth = _number(f"{field}.fit_depth", entry.get("fit_depth", DEFAULT_FIT_DEPTH))
    return FingertipSpec(finger=str(finger), element="body" if element == "link" else element,
                         name=name, radius=radius, pos=pos, fit_depth=depth, key=element)


def _per_joint(field: str, values) -> dict[str, float]:
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise HandConfigError(field, f"expected a table of joint name = number, got {values!r}")
    return {str(k): _number(f"{field}.{k}", v) for k, v in values.items()}


def fingertips(mapping) -> tuple[FingertipSpec, ...]:
    """The FingertipSpecs of a {finger: entry} mapping, in its order."""
    if not isinstance(mapping, dict) or not mapping:
        raise HandConfigError("fingertips", "expected a table with one entry per finger")
    return tuple(fingertip(finger, entry) for finger, entry in mapping.items())


def from_mapping(mapping: dict, base: Path, default_name: str = "hand") -> HandConfig:
    """A HandConfig from a parsed mapping; `model` is resolved against `base`."""
    if not isinstance(mapping, dict):
        raise HandConfigError("hand", f"expected a table, got {type(mapping).__name__}")
    unknown = sorted(set(mapping) - set(CONFIG_KEYS))
    if unknown:
        raise HandConfigError(unknown[0], f"unknown key; expected {', '.join(CONFIG_KEYS)}")
    if "model" not in mapping or not isinstance(mapping["model"], str):
        raise HandConfigError("model", "expected the path of an MJCF or URDF file")
    model = Path(mapping["model"]).expanduser()
    model = model if model.is_absolute() else base / model
    if not model.is_file():
        raise HandConfigError("model", f"file {str(model)!r} not found")
    if "fingertips" not in mapping:
        raise HandConfigError("fingertips", "missing; expected a table per finger")
    name = mapping.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise HandConfigError("name", f"expected a name, got {name!r}")
    return HandConfig(model=model, name=name, fingertips=fingertips(mapping["fingertips"]),
                      tau_max=_per_joint("tau_max", mapping.get("tau_max")),
                      stiffness=_per_joint("stiffness", mapping.get("stiffness")))


def read(path) -> HandConfig:
    """A HandConfig from a TOML or YAML file."""
    path = Path(path)
    text = path.read_text()
    try:
        if path.suffix.lower() == ".toml":
            mapping = tomllib.loads(text)
        else:
            import yaml
            mapping = yaml.safe_load(text)
    except Exception as error:  # tomllib / yaml parse errors
        raise HandConfigError("hand", f"cannot parse {str(path)!r}: {error}") from error
    return from_mapping(mapping, path.parent, default_name=path.stem)
