"""Stack the compiled models of K designs of one topology into one batched Brax `System`.

Every candidate's XML is compiled on the CPU by MuJoCo (`brax.io.mjcf.loads`: MuJoCo compile, then
`mjx.put_model`), never edited in place, so geometry-derived quantities (masses, inertias, subtree
masses, bounding radii) are MuJoCo's own. The array leaves (`jax.Array` fields) of the systems are
then stacked on a new leading axis; the non-array fields are pytree *metadata* (structure) and must
be equal for `vmap` to accept the stack.

Three metadata fields legitimately differ between designs of one topology (DESIGN.md §6,
tests/batched/test_stacking.py checks this per task) and are made common here:

- `key_qpos` (numpy keyframes): MJX physics never reads them; each candidate's own initial pose
  (`key_qpos[0]`) is carried separately as `init_q`, a stacked array.
- `mj_model` (the host `MjModel` Brax keeps for rendering): never read by the MJX pipeline.
- `_impl.geom_rbound_hfield` (numpy bounding radii used only to size height-field collision
  patches): without height fields it is never read, so the task template's value is used; with
  height fields the element-wise maximum over the batch (a conservative bound).

Every other metadata field must equal the task template's (the default design), or stacking stops
with a `StructureMismatch` naming the candidate and the fields. Because the three fields are set
to the *template's* values (not to values derived from the batch), the stacked system's pytree
structure is the same for every batch of a task: a new round of designs is a new *value* of the
same input type, so the compiled trainer is reused (docs/batched-training.md, "What recompiles").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import shared.quiet_imports  # noqa: F401  (must run before brax and mujoco.mjx are imported)

# isort: split
import jax
import jax.numpy as jp
import numpy as np

# Metadata fields that may differ between designs of one topology, as attribute paths.
KEYFRAMES = ("key_qpos",)
HOST_MODEL = ("mj_model",)
HFIELD_BOUNDS = ("_impl", "geom_rbound_hfield")
DESIGN_DEPENDENT_METADATA = (KEYFRAMES, HOST_MODEL, HFIELD_BOUNDS)


class StructureMismatch(ValueError):
    """A design whose compiled model differs from the task's topology in a structural field."""

    def __init__(self, candidate: int, fields: list[str], detail: str = ""):
        self.candidate = candidate
        self.fields = fields
        message = (f"design {candidate} cannot be batched with the task's other designs: its compiled model "
                   f"differs in the structural field(s) {', '.join(fields)}")
        super().__init__(message + (f" ({detail})" if detail else "") +
                         "; only array-valued fields (sizes, masses, positions, ...) may differ within a batch")


@dataclass(frozen=True)
class StackedDesigns:
    """K designs as one batched system: `sys` leaves and `init_q` have a leading axis of K."""

    sys: Any  # brax.base.System with stacked array leaves
    init_q: jax.Array  # (K, nq) float32: each design's initial pose (its first keyframe)
    count: int


def load_system(xml: str):
    """The Brax system of one design: MuJoCo compiles the XML on the CPU, then `mjx.put_model`."""
    from brax.io import mjcf

    return mjcf.loads(xml)


def initial_pose(system) -> jax.Array:
    """The design's first keyframe as float32 (what CoDesignEnv starts every episode from)."""
    return jp.asarray(np.asarray(system.key_qpos)[0], dtype=jp.float32)


# ---- metadata walk ---------------------------------------------------------------------------------
def _metadata(node: Any, path: tuple[str, ...], out: dict[tuple[str, ...], Any]) -> None:
    """Collect every non-array field of a (nested) MJX/Brax dataclass by attribute path."""
    if isinstance(node, jax.Array):
        return
    if dataclasses.is_dataclass(node) and not isinstance(node, type):
        for f in dataclasses.fields(node):
            _metadata(getattr(node, f.name), (*path, f.name), out)
        return
    if isinstance(node, (list, tuple)) and any(
            isinstance(x, jax.Array) or dataclasses.is_dataclass(x) for x in node):
        for i, x in enumerate(node):
            _metadata(x, (*path, str(i)), out)
        return
    out[path] = node


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b, equal_nan=True))
    if type(a).__module__.startswith("mujoco") and not isinstance(a, (int, float, str)):
        return a is b  # host MjModel objects compare by identity (as pytree metadata does)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return a is b


def structural_differences(a, b) -> list[str]:
    """Dotted paths of the metadata (non-array) fields in which two systems differ."""
    ma, mb = {}, {}
    _metadata(a, (), ma)
    _metadata(b, (), mb)
    paths = sorted(set(ma) | set(mb))
    return [".".join(p) for p in paths if p not in ma or p not in mb or not _same(ma[p], mb[p])]


def _get(node: Any, path: tuple[str, ...]) -> Any:
    for name in path:
        node = getattr(node, name)
    return node


def _set(node: Any, path: tuple[str, ...], value: Any) -> Any:
    if len(path) == 1:
        return dataclasses.replace(node, **{path[0]: value})
    return dataclasses.replace(node, **{path[0]: _set(getattr(node, path[0]), path[1:], value)})


# ---- stacking ----------------------------------------------------------------------------------------
def common_structure(systems: Sequence[Any], template) -> list[Any]:
    """The systems with their design-dependent metadata made common (module docstring), checked to have
    the template's structure in every other field; raises StructureMismatch otherwise."""
    if not systems:
        raise ValueError("no designs to stack (got an empty list)")
    has_hfield = int(getattr(template, "nhfield", 0)) > 0
    if has_hfield:
        bounds = np.max(np.stack([np.asarray(_get(s, HFIELD_BOUNDS)) for s in systems]), axis=0)
    else:
        bounds = _get(template, HFIELD_BOUNDS)
    out = []
    for i, system in enumerate(systems):
        system = _set(system, KEYFRAMES, _get(template, KEYFRAMES))
        system = _set(system, HOST_MODEL, _get(template, HOST_MODEL))
        system = _set(system, HFIELD_BOUNDS, bounds)
        differences = structural_differences(system, template)
        if differences:
            raise StructureMismatch(i, differences)
        if jax.tree_util.tree_structure(system) != jax.tree_util.tree_structure(template):
            raise StructureMismatch(i, ["<pytree structure>"], "the field layout differs")
        shapes = [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(system)]
        want = [(x.shape, x.dtype) for x in jax.tree_util.tree_leaves(template)]
        if shapes != want:
            bad = [".".join(str(k) for k in path) for (path, _), s, w in zip(
                jax.tree_util.tree_flatten_with_path(system)[0], shapes, want, strict=True) if s != w]
            raise StructureMismatch(i, bad[:8], "array shapes or dtypes differ")
        out.append(system)
    return out


def stack_systems(systems: Sequence[Any]):
    """One system whose every array leaf has a leading axis of len(systems) (structures must be equal)."""
    return jax.tree_util.tree_map(lambda *leaves: jp.stack(leaves), *systems)


def stack_designs(xmls: Sequence[str], template) -> StackedDesigns:
    """Compile every XML with MuJoCo, make the metadata common, check the structure, stack."""
    systems = [load_system(xml) for xml in xmls]
    init_q = jp.stack([initial_pose(s) for s in systems])
    stacked = stack_systems(common_structure(systems, template))
    return StackedDesigns(sys=stacked, init_q=init_q, count=len(systems))


def take(tree: Any, index: int) -> Any:
    """The `index`-th element of every leaf of a stacked tree."""
    return jax.tree_util.tree_map(lambda x: x[index], tree)
