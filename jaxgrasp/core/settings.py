"""The settings of a grasp problem, held once: the paper's Table II setting as
the defaults (`TABLE2`), the limits every accepted value must meet, and the
check of a whole setting (`GraspSettings.checked`) that the command line,
the experiment configs and the Python API (`contacts.grasp_problem`'s
settings) share. Case files (`jaxgrasp.io.case`) check their JSON against the
same limits.

Units are SI: metres, newtons, newton metres.
"""

from __future__ import annotations

import dataclasses
import math

from jaxgrasp.core.types import ContactModel, Formulation, NmuFriction

MAX_MAGNITUDE = 1e9
"""Largest |x| of a number that has no range of its own (`RANGES`)."""

RANGES = {
    "position": (10.0, None), "rews.cm_deviation": (10.0, None),
    "p_max_object": (1.0, None), "p_max_finger": (1.0, None),
    "radius": (1e9, 1e-6), "mu_s": (1e3, 1e-6), "mu_m": (10.0, 1e-5),
    "tau_max": (1e6, 1e-6), "stiffness": (1e9, 1e-6),
    "rews.load": (1e6, 1e-6), "rews.vertices": (1e6, None),
    "jacobian": (1e3, None), "jacobian_dq": (1e3, None),
}
"""(largest |x|, smallest value of a positive quantity) per field (SI units:
m, N, N m, rad): a hand's sizes, forces and torques with a margin of several
orders of magnitude, narrow enough that LP (29) of any accepted case stays
within what float64 and HiGHS solve (a torque limit of 1e-9 beside 1e9, or a
CM box of 1e9 m, gave LPs that HiGHS could not). A contact field's key is its
name without the contact's index."""

MIN_FACETS = 3
MAX_FACETS = 64
"""Most sides of the linearised friction cone: 64 facets are within
1 - cos(pi / 64) = 0.12 % of the circular cone, and the LP grows with them."""

STRUCTURE_FIELDS = ("model", "formulation", "facets", "nmu_friction")
"""Settings that fix a problem's structure (the LP's shape and code)."""

DATA_FIELDS = ("load", "gravity", "cm_deviation", "mu_s", "mu_m", "p_max_object",
               "p_max_finger")
"""Settings that only fill arrays of the problem."""


class SettingsError(ValueError):
    """A setting that cannot be used; `field` names it."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclasses.dataclass(frozen=True)
class GraspSettings:
    """One grasp's settings; the defaults are the paper's Table II setting.

    model: "fpc" or "soft"; formulation: "uncertain" (29) or "conventional"
    (6); facets: sides m of the friction pyramid; nmu_friction: the mu inside
    n_mu of (18) ("equivalent": mu_eq of (19), or "original"); load [N] along
    the direction `gravity`, with a CM box of half-widths `cm_deviation` [m]
    (the REWS of Sec. V-A); mu_s; mu_m [m] (soft finger); p_max_object (P°max)
    and p_max_finger (P^F_max) [m].
    """

    model: str = "fpc"
    formulation: str = "uncertain"
    facets: int = 8
    nmu_friction: str = "equivalent"
    load: float = 1.0
    gravity: tuple = (0.0, -1.0, 0.0)
    cm_deviation: tuple = (0.0, 0.0, 0.0)
    mu_s: float = 0.3
    mu_m: float = 0.1
    p_max_object: float = 0.003
    p_max_finger: float = 0.003

    @classmethod
    def from_dict(cls, settings: dict) -> GraspSettings:
        """The settings of a dict of fields (the others keep their defaults);
        SettingsError naming the first unknown key."""
        unknown = sorted(set(settings) - set(STRUCTURE_FIELDS + DATA_FIELDS))
        if unknown:
            raise SettingsError(unknown[0], "unknown setting; expected one of "
                                + ", ".join(STRUCTURE_FIELDS + DATA_FIELDS))
        return cls(**settings)

    def checked(self) -> GraspSettings:
        """These settings with every value checked and in one spelling
        (enum values as strings, numbers as floats, vectors as tuples);
        SettingsError naming the first field that is out of its limits."""
        model = _choice("model", self.model, ContactModel)
        soft = model == ContactModel.SOFT.value
        return GraspSettings(
            model=model,
            formulation=_choice("formulation", self.formulation, Formulation),
            facets=_facets(self.facets),
            nmu_friction=_choice("nmu_friction", self.nmu_friction, NmuFriction),
            load=_number("load", self.load, positive=True, limit="rews.load"),
            gravity=_direction(self.gravity),
            cm_deviation=_vector("cm_deviation", self.cm_deviation, limit="rews.cm_deviation"),
            mu_s=_number("mu_s", self.mu_s, positive=True),
            # FPC does not use mu_m; a soft finger needs one within its range.
            mu_m=_number("mu_m", self.mu_m, positive=soft, limit="mu_m"),
            p_max_object=_number("p_max_object", self.p_max_object),
            p_max_finger=_number("p_max_finger", self.p_max_finger))

    def structure(self) -> dict:
        return {k: getattr(self, k) for k in STRUCTURE_FIELDS}

    def data(self) -> dict:
        return {k: getattr(self, k) for k in DATA_FIELDS}


TABLE2 = GraspSettings()
"""The paper's Table II setting: FPC, (29), 8 facets, 1 N along -y, perfect
CM, mu_s = 0.3, mu_m = 0.1 m, P°max = P^F_max = 3 mm."""


def _choice(field, value, enum) -> str:
    try:
        return enum(value).value
    except ValueError:
        raise SettingsError(field, f"expected one of {[e.value for e in enum]}, "
                            f"got {value!r}") from None


def _facets(value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) and not (
            isinstance(value, float) and value.is_integer()):
        raise SettingsError("facets", f"expected an integer from {MIN_FACETS} to {MAX_FACETS}, "
                            f"got {value!r}")
    if not MIN_FACETS <= int(value) <= MAX_FACETS:
        raise SettingsError("facets", f"expected an integer from {MIN_FACETS} to {MAX_FACETS}, "
                            f"got {int(value)}")
    return int(value)


def _number(field, value, *, positive=False, limit=None) -> float:
    """A finite number, > 0 (positive) or >= 0, within RANGES[limit or field]."""
    wanted = "a positive number" if positive else "a number >= 0"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SettingsError(field, f"expected {wanted}, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise SettingsError(field, f"expected {wanted}, got {value!r}")
    largest, smallest = RANGES.get(limit or field, (MAX_MAGNITUDE, None))
    if value > largest or (positive and smallest and value < smallest):
        low = f"{smallest:g}" if positive and smallest else "0"
        raise SettingsError(field, f"expected {wanted} from {low} to {largest:g} (SI units), "
                            f"got {value:g}")
    return value


def _vector(field, value, *, limit=None) -> tuple:
    try:
        values = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise SettingsError(field, f"expected 3 numbers, got {value!r}") from None
    largest = RANGES.get(limit or field, (MAX_MAGNITUDE, None))[0]
    if len(values) != 3 or not all(math.isfinite(v) and abs(v) <= largest for v in values):
        raise SettingsError(field, f"expected 3 finite numbers of magnitude <= {largest:g}, "
                            f"got {value!r}")
    return values


def _direction(value) -> tuple:
    values = _vector("gravity", value)
    if not any(values):
        raise SettingsError("gravity", "expected a nonzero direction")
    return values
