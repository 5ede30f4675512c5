"""State layouts declared once, as named blocks, and everything derived from them.

A state is a flat float64 array made of named *blocks*: unit quaternions (4 numbers, 3 in the
error state, where covariances live: a rotation vector) and vectors (``size`` numbers, the same
in the error state). Quaternion blocks come first (the filter core's convention, see
:mod:`qukf.filters.manifold`). A model declares its blocks once, with their unit, frame, default
initial standard deviation and default process-noise density; every offset, slice, size and
noise diagonal is derived from that declaration here, so that no other module spells out
``19``, ``18`` or a slice of a state.

:data:`PHYSICAL` is the physical state of a rigid body guided by a person,
``[q_wb, r_w, v_w, omega_b, F_h, M_h]``: what the truth records and what every estimator
reports, whatever its own model state is (:mod:`qukf.models`).
"""

from __future__ import annotations

import builtins
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
BlockKind = Literal["quaternion", "vector"]

QUATERNION_SIZE = 4
QUATERNION_ERROR_SIZE = 3


@dataclass(frozen=True)
class Block:
    """One named block of a state.

    name : e.g. ``"q_wb"``; frames and units belong in the name where they help.
    kind : ``"quaternion"`` (a unit quaternion ``[w, x, y, z]``, 3 error components, a
        rotation vector in rad) or ``"vector"``.
    size : numbers in the state (4 for a quaternion).
    unit, frame, description : documentation, used in tables and error messages.
    sigma0 : default initial standard deviation per *error* component (in ``unit``, rad for
        a quaternion); ``P0 = diag(sigma0^2)``.
    q : default continuous process-noise density per error component (``unit^2 / s``);
        the per-step noise is ``Q dt`` (paper, below eq. (42)).
    """

    name: str
    kind: BlockKind
    size: int
    unit: str
    frame: str = ""
    sigma0: tuple[float, ...] = ()
    q: tuple[float, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        if self.kind == "quaternion" and self.size != QUATERNION_SIZE:
            raise ValueError(f"block {self.name}: a quaternion has {QUATERNION_SIZE} numbers, got {self.size}")
        if self.kind not in ("quaternion", "vector"):
            raise ValueError(f"block {self.name}: kind must be 'quaternion' or 'vector', got {self.kind!r}")
        if self.size < 1:
            raise ValueError(f"block {self.name}: size must be >= 1, got {self.size}")
        for label, values in (("sigma0", self.sigma0), ("q", self.q)):
            if values and len(values) != self.error_size:
                raise ValueError(f"block {self.name}: {label} must have {self.error_size} numbers, got {len(values)}")

    @property
    def error_size(self) -> int:
        """Numbers of the block in the error state (3 for a quaternion)."""
        return QUATERNION_ERROR_SIZE if self.kind == "quaternion" else self.size


def quaternion(name: str, frame: str, sigma0: float, q: float, description: str = "") -> Block:
    """A unit-quaternion block with the same ``sigma0`` (rad) and ``q`` (rad^2/s) on each axis."""
    return Block(name, "quaternion", QUATERNION_SIZE, "rad", frame, (sigma0,) * 3, (q,) * 3, description)


def vector(name: str, unit: str, frame: str, sigma0: float, q: float, size: int = 3, description: str = "") -> Block:
    """A vector block with the same ``sigma0`` and ``q`` on each component."""
    return Block(name, "vector", size, unit, frame, (sigma0,) * size, (q,) * size, description)


@dataclass(frozen=True)
class StateLayout:
    """An ordered set of blocks, quaternion blocks first; all sizes and offsets derive from it.

    ``nx`` numbers in the state, ``n`` in the error state, ``nq`` quaternion blocks.
    """

    name: str
    blocks: tuple[Block, ...]
    _offsets: dict[str, tuple[int, int]] = field(init=False, repr=False, compare=False)
    # The sizes, counted once (the estimators read them per sample).
    _sizes: tuple[int, int, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = [b.name for b in self.blocks]
        if len(set(names)) != len(names):
            raise ValueError(f"layout {self.name}: block names must be unique, got {names}")
        kinds = [b.kind for b in self.blocks]
        first_vector = next((i for i, k in enumerate(kinds) if k == "vector"), len(kinds))
        if "quaternion" in kinds[first_vector:]:
            raise ValueError(f"layout {self.name}: quaternion blocks must come first, got {names}")
        offsets: dict[str, tuple[int, int]] = {}
        o = e = 0
        for b in self.blocks:
            offsets[b.name] = (o, e)
            o += b.size
            e += b.error_size
        object.__setattr__(self, "_offsets", offsets)
        object.__setattr__(self, "_sizes", (o, e, sum(1 for b in self.blocks if b.kind == "quaternion")))

    def __iter__(self) -> Iterator[Block]:
        return iter(self.blocks)

    def __contains__(self, name: object) -> bool:
        return name in self._offsets

    @property
    def names(self) -> tuple[str, ...]:
        """The block names, in order."""
        return tuple(b.name for b in self.blocks)

    @property
    def nx(self) -> int:
        """Numbers in the state."""
        return self._sizes[0]

    @property
    def n(self) -> int:
        """Numbers in the error state (the covariance is n x n)."""
        return self._sizes[1]

    @property
    def nq(self) -> int:
        """Quaternion blocks (the leading ones)."""
        return self._sizes[2]

    def block(self, name: str) -> Block:
        """The block called ``name`` (a ``KeyError`` naming the layout's blocks otherwise)."""
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(f"layout {self.name} has no block {name!r}; its blocks: {list(self.names)}")

    def offset(self, name: str) -> int:
        """Index of the block's first number in the state."""
        self.block(name)
        return self._offsets[name][0]

    def error_offset(self, name: str) -> int:
        """Index of the block's first number in the error state."""
        self.block(name)
        return self._offsets[name][1]

    def slice(self, name: str) -> builtins.slice:
        """The block's numbers in the state."""
        o = self.offset(name)
        return slice(o, o + self.block(name).size)

    def error_slice(self, name: str) -> builtins.slice:
        """The block's numbers in the error state."""
        e = self.error_offset(name)
        return slice(e, e + self.block(name).error_size)

    def offset_or(self, name: str, missing: int = -1) -> int:
        """:meth:`offset`, or ``missing`` when the layout has no such block."""
        return self.offset(name) if name in self else missing

    def error_offset_or(self, name: str, missing: int = -1) -> int:
        """:meth:`error_offset`, or ``missing`` when the layout has no such block."""
        return self.error_offset(name) if name in self else missing

    def _diagonal(self, what: str, overrides: Mapping[str, Sequence[float]] | None) -> Array:
        out: list[float] = []
        overrides = dict(overrides or {})
        for b in self.blocks:
            values = overrides.pop(b.name, None)
            if values is None:
                values = getattr(b, what)
                if not values:
                    raise ValueError(f"layout {self.name}: block {b.name} declares no default {what}")
            elif len(values) != b.error_size:
                raise ValueError(f"{what}.{b.name}: must have {b.error_size} numbers, got {len(values)}")
            out.extend(float(v) for v in values)
        if overrides:
            unknown = sorted(overrides)[0]
            raise ValueError(f"{what}.{unknown}: no such block in the {self.name} state; its blocks: "
                             f"{list(self.names)}")
        return np.asarray(out, dtype=np.float64)

    def sigma0(self, overrides: Mapping[str, Sequence[float]] | None = None) -> Array:
        """Initial standard deviations (n,): the declared defaults, ``overrides`` by block name."""
        return self._diagonal("sigma0", overrides)

    def q_density(self, overrides: Mapping[str, Sequence[float]] | None = None) -> Array:
        """Continuous process-noise densities (n,), per second: defaults, ``overrides`` by block."""
        return self._diagonal("q", overrides)

    def p0(self, overrides: Mapping[str, Sequence[float]] | None = None) -> Array:
        """Initial covariance (n, n) ``diag(sigma0^2)``."""
        return np.diag(self.sigma0(overrides) ** 2)

    def table(self) -> str:
        """A markdown table of the blocks (name, kind, size, unit, frame, sigma0, q)."""
        lines = ["| block | kind | numbers | unit | frame | sigma0 | q (per s) |", "|---|---|---|---|---|---|---|"]
        for b in self.blocks:
            lines.append(f"| {b.name} | {b.kind} | {b.size} | {b.unit} | {b.frame} | "
                         f"{', '.join(f'{v:g}' for v in b.sigma0)} | {', '.join(f'{v:g}' for v in b.q)} |")
        return "\n".join(lines) + "\n"


# The physical state of a rigid body guided by a person: what the truth records and
# every estimator reports. Its defaults are not used by any filter (each model declares its own).
PHYSICAL = StateLayout("physical", (
    Block("q_wb", "quaternion", 4, "rad", "body to world", description="attitude, rotates body vectors into the world"),
    Block("r_w", "vector", 3, "m", "world", description="position of the centre of mass"),
    Block("v_w", "vector", 3, "m/s", "world", description="velocity of the centre of mass"),
    Block("omega_b", "vector", 3, "rad/s", "body", description="angular rate"),
    Block("F_h", "vector", 3, "N", "world", description="human force"),
    Block("M_h", "vector", 3, "N m", "body", description="human torque"),
))
# The rigid body's kinematic state (the plant's state): the physical state without the wrench.
KINEMATIC_BLOCKS = ("q_wb", "r_w", "v_w", "omega_b")
WRENCH_BLOCKS = ("F_h", "M_h")
KINEMATIC = StateLayout("kinematic", tuple(b for b in PHYSICAL.blocks if b.name in KINEMATIC_BLOCKS))
