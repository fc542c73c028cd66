"""Pytree dataclasses and enumerations shared by the pipeline stages.

Arrays are pytree leaves; sizes and modelling choices (contact model, number
of facets, formulation) are static fields, so one jitted kernel serves every
grasp of the same shape and `jax.vmap` batches over the leading axis of the
leaves (MJX style: kernels for one instance, vmapped outside).
"""

from __future__ import annotations

import dataclasses
import enum
import pickle
from typing import Any

import jax
import jax.export  # noqa: F401 (register_pytree_node_serialization)
import jax.numpy as jnp
import numpy as np

Array = Any


def static_field(**kwargs):
    """A dataclass field that is pytree metadata (hashed by jit), not a leaf."""
    return dataclasses.field(metadata={"static": True}, **kwargs)


def pytree_dataclass(cls):
    """Frozen dataclass registered as a pytree; `static_field`s are metadata."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.metadata.get("static")]
    data = [f.name for f in fields if not f.metadata.get("static")]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    # Exported programs (`programs.py`) store their argument and result trees.
    jax.export.register_pytree_node_serialization(
        cls, serialized_name=f"{cls.__module__}.{cls.__qualname__}",
        serialize_auxdata=pickle.dumps, deserialize_auxdata=pickle.loads)
    cls.replace = lambda self, **kw: dataclasses.replace(self, **kw)
    return cls


class ContactModel(str, enum.Enum):
    """Contact models of Sec. II: frictional point contact and soft finger."""

    FPC = "fpc"
    SOFT = "soft"

    @property
    def wrench_dim(self) -> int:
        """Components of one contact wrench: [f] (3) or [f; phi] (4)."""
        return 3 if self is ContactModel.FPC else 4


class Formulation(str, enum.Enum):
    """Which LP is built: the paper's (29) or the conventional (6)."""

    UNCERTAIN = "uncertain"
    CONVENTIONAL = "conventional"


class NmuFriction(str, enum.Enum):
    """Friction coefficient used inside n_mu of (18) (docs/paper.md)."""

    EQUIVALENT = "equivalent"  # mu_eq of (19): reproduces Table II
    ORIGINAL = "original"  # mu_s as printed


class Status(enum.IntEnum):
    """Outcome of one grasp; `message` says what it means and what to try."""

    GRASPABLE = 0
    CANNOT_GRASP = 1
    FRICTION_INFEASIBLE = 2
    INVALID_INPUT = 3
    NOT_CONVERGED = 4
    UNREACHABLE = 5

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> "Status":
        """The Status whose `label` this is (as written in JSON records)."""
        return cls[label.upper()]

    @property
    def message(self) -> str:
        return _STATUS_MESSAGES[self]


_STATUS_MESSAGES = {
    Status.GRASPABLE: "rho* <= 1: the joints can apply the planned internal "
    "wrenches for every REWS vertex and every contact error up to P_max.",
    Status.CANNOT_GRASP: "rho* > 1: friction can be kept but the torque limits "
    "are exceeded; reduce the load or the uncertainty, or try another posture.",
    Status.FRICTION_INFEASIBLE: "no internal wrench keeps every contact inside "
    "its (shifted) friction cone for every REWS vertex (or mu_eq <= 0): the "
    "uncertainty is too large for these contacts; move the contacts or reduce "
    "P_max / the CM box.",
    Status.INVALID_INPUT: "the grasp cannot be analysed: its grasp matrix is "
    "rank-deficient or it has no internal forces (add or move contacts), or its "
    "data are not finite or overflow float64 in LP (29) (check the units: SI).",
    Status.NOT_CONVERGED: "the LP solver stopped at its iteration limit before "
    "its tolerance: raise its max_iters (Python API) or use the HiGHS reference "
    "solver (--solver highs).",
    Status.UNREACHABLE: "inverse kinematics could not put the fingertips on the "
    "contact targets (out of reach, joint limits or overlapping fingertips); "
    "sample other contacts or start IK from another posture.",
}


@pytree_dataclass
class Contacts:
    """Contacts of one grasp, in the object frame (origin at the estimated CM).

    Shapes for nc contacts, nq hand joints and r = 3 (FPC) or 4 (soft) rows:
      position (nc, 3) [m]; normal (nc, 3) unit, pointing into the object;
      tangent (nc, 3) first tangent t1 (unit, orthogonal to the normal);
      curvature (nc,) 1/rad [1/m], 0 for a flat face (rad of (9));
      jacobian (nc, r, nq): contact point velocity (and, soft, angular velocity
        about n) per joint velocity, object-frame components;
      jacobian_dq (nc, 3, nq, nq): [c, a, k, l] = d jacobian[c, a, k] / d q_l
        of the position rows (used by (26));
      joint_mask (nc, nq): 1 where joint k lies on contact c's kinematic chain
        (the sum over j of (28));
      finger (nc,) int: finger index of each contact;
      chain (nc, K) int: the joints that can move contact c (its chain's),
        padded with -1 (`chain_indices`): every column of jacobian and every
        k and l of jacobian_dq outside it is zero, and so is joint_mask, so
        that (26) is computed on K x K blocks instead of nq x nq (K = nq
        where the chains are not known).
    """

    position: Array
    normal: Array
    tangent: Array
    curvature: Array
    jacobian: Array
    jacobian_dq: Array
    joint_mask: Array
    finger: Array
    chain: Array

    @property
    def num_contacts(self) -> int:
        return self.position.shape[-2]

    @property
    def num_joints(self) -> int:
        return self.jacobian.shape[-1]


def chain_indices(support, length: int | None = None) -> np.ndarray:
    """`Contacts.chain` (n, length) int from a support (n, nq) of booleans: the
    indices where each row is true, ascending, padded with -1 to `length`
    (default: the longest row)."""
    support = np.asarray(support, bool)
    rows = [np.flatnonzero(row) for row in support]
    length = max((len(r) for r in rows), default=0) if length is None else length
    if any(len(r) > length for r in rows):
        raise ValueError(f"chain_indices: a row has more than length = {length} joints")
    out = np.full((len(rows), length), -1, dtype=np.int32)
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
    return out


@pytree_dataclass
class Switches:
    """Traced replacements of a grasp's static choices, and the masks of its padding.

    A problem that carries Switches is built as one member of a grasp family
    (`family.py`): its static `formulation` is UNCERTAIN and its static
    `nmu_friction` is ignored, and these arrays choose per grasp instead, so
    that one compiled program serves every grasp of the family.

    conventional () bool: LP (6) (no margins: P°max and P^F_max read as 0 and
      mu_s in the cones) in place of (29); the rows that (29) has and (6) has
      not (the soft finger's further sign copies) never bind.
    nmu_original () bool: mu_s inside n_mu of (18) (`NmuFriction.ORIGINAL`),
      else mu_eq of (19).
    joints (nq,) bool: False on padding joints, whose torque rows never bind.
    facets () int: the grasp's number of cone facets, at most the static
      `GraspProblem.facets` (the family's); the cone rows beyond it never bind.
    """

    conventional: Array
    nmu_original: Array
    joints: Array
    facets: Array


@pytree_dataclass
class GraspProblem:
    """Everything LP (29) / (6) needs for one grasp (or a batch, leading axis).

    rews (nv, 6): REWS vertices w_vl = [f; m] (3); tau_max (nq,) [N m];
    stiffness (nq,) joint stiffness K of (1) [N m/rad] or None;
    mu_s, mu_m (mu_m a length [m], soft only); p_max_object (P°max) and
    p_max_finger (P^F_max) [m] of (2); switches: None, or the traced choices
    and padding masks of a grasp family (`Switches`).
    """

    contacts: Contacts
    rews: Array
    tau_max: Array
    mu_s: Array
    mu_m: Array
    p_max_object: Array
    p_max_finger: Array
    stiffness: Array | None = None
    switches: Switches | None = None
    model: ContactModel = static_field(default=ContactModel.FPC)
    facets: int = static_field(default=8)
    formulation: Formulation = static_field(default=Formulation.UNCERTAIN)
    nmu_friction: NmuFriction = static_field(default=NmuFriction.EQUIVALENT)

    def __post_init__(self):
        # Accept the strings of the case files for the static choices.
        for name, enum_cls in (("model", ContactModel), ("formulation", Formulation),
                               ("nmu_friction", NmuFriction)):
            object.__setattr__(self, name, enum_cls(getattr(self, name)))


@pytree_dataclass
class LP:
    """Dense inequality-form LP: min c.x  s.t.  A x <= b (x free).

    For grasp LPs x = [gamma; rho] (plus auxiliary variables in the reference
    forms of `program`), rho last among the main variables.
    """

    c: Array
    A: Array
    b: Array


def is_free(lower, upper) -> bool:
    """Whether x has no bounds: lower and upper both None.

    Known when a program is traced, so a solver gives a free LP (the grasp
    LP (29): x = [gamma; rho]) no bound rows at all.
    """
    return lower is None and upper is None


def filled_bounds(lower, upper, shape, dtype):
    """(lower, upper) as arrays of `shape` and `dtype`; a missing (None) bound
    is -inf (lower) or +inf (upper), a given one is broadcast."""
    def fill(bound, missing):
        if bound is None:
            return jnp.full(shape, missing, dtype)
        return jnp.broadcast_to(jnp.asarray(bound, dtype), shape)
    return fill(lower, -jnp.inf), fill(upper, jnp.inf)
