"""The SMPL body model as a JAX pytree, built and validated from the official file arrays.

:func:`model_from_arrays` checks every key's shape and content, precomputes the rest-joint
regression, and names the file and key of any problem; the forward pass is ``smpl.lbs``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .skeletons import SMPL_PARENTS, SMPL_TOE_VERTICES, depth_levels

__all__ = [
    "SMPLModel",
    "SMPLOutput",
    "SMPLFileError",
    "model_from_arrays",
    "stack_blend_directions",
]

_ROOT_SENTINELS = (-1, 4294967295)
# Vertex count of SMPL's own mesh, for which we know good toe vertices.
_SMPL_NUM_VERTICES = 6890
# Vertices per foot for the fallback toe points of other meshes.
_FALLBACK_TOE_VERTICES = 8


class SMPLFileError(ValueError):
    """A model file or array set is missing, unreadable or malformed; the message names it."""


@dataclasses.dataclass(frozen=True)
class SMPLModel:
    """An SMPL-format body model. A JAX pytree: arrays are leaves, the topology is static.

    Shapes (V vertices, F faces, J joints, S shape components, P = 9 (J - 1)):

    Attributes:
      v_template: (V, 3) rest-pose mean-shape vertices, metres.
      shapedirs: (V, 3, S) shape blend directions (official layout).
      posedirs: (V, 3, P) pose-corrective directions (official layout).
      J_regressor: (J, V) dense joint regressor.
      weights: (V, J) skinning weights (rows sum to 1).
      faces: (F, 3) int32 triangle vertex indices.
      J_template: (J, 3) ``J_regressor @ v_template`` (precomputed).
      J_shapedirs: (J, 3, S) ``J_regressor`` applied to ``shapedirs`` (precomputed).
      toe_vertices: (2, T) int32 left/right toe vertex sets, or None when unknown.
      parents: static tuple, parent of each joint (-1 for the root).
      blend_directions: (S + P + 1, 3 V) ``shapedirs``, ``posedirs`` and ``v_template`` stacked
        (the S shape rows, the P pose rows, then the template row) with columns ordered
        (coordinate, vertex): the layout the forward pass multiplies in one product, whose
        result is the posed rest vertices as x, y and z planes (``smpl.lbs``; precomputed by
        :func:`model_from_arrays`, 17 MB more for SMPL in float32). The template comes last so
        that float32 accumulation adds it to the small blend offsets once, at the end. None in a
        hand-built model: the forward pass then uses ``v_template``, ``shapedirs`` and
        ``posedirs`` directly.
      weights_by_joint: (J, V) ``weights`` transposed, the layout the forward pass skins with
        when it uses ``blend_directions`` (precomputed by :func:`model_from_arrays`; None in a
        hand-built model).
      A copy with other ``v_template``, ``shapedirs``, ``posedirs`` or ``weights``
      (``dataclasses.replace``) must set these two anew (:func:`stack_blend_directions`,
      ``weights.T``) or to None.
    """

    v_template: Any
    shapedirs: Any
    posedirs: Any
    J_regressor: Any
    weights: Any
    faces: Any
    J_template: Any
    J_shapedirs: Any
    toe_vertices: Any
    parents: tuple = SMPL_PARENTS
    blend_directions: Any = None
    weights_by_joint: Any = None

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[-2])

    @property
    def num_joints(self) -> int:
        return len(self.parents)

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[-1])

    @property
    def dtype(self):
        return self.v_template.dtype

    @property
    def levels(self) -> tuple[tuple[int, ...], ...]:
        """Joints grouped by kinematic-tree depth (static)."""
        return depth_levels(self.parents)

    def astype(self, dtype) -> "SMPLModel":
        """The same model with its float arrays cast to ``dtype``."""
        cast = lambda a: None if a is None else jnp.asarray(a, dtype)  # noqa: E731
        return dataclasses.replace(
            self,
            v_template=cast(self.v_template),
            shapedirs=cast(self.shapedirs),
            posedirs=cast(self.posedirs),
            J_regressor=cast(self.J_regressor),
            weights=cast(self.weights),
            J_template=cast(self.J_template),
            J_shapedirs=cast(self.J_shapedirs),
            blend_directions=cast(self.blend_directions),
            weights_by_joint=cast(self.weights_by_joint),
        )


_DATA_FIELDS = [f.name for f in dataclasses.fields(SMPLModel) if f.name != "parents"]
jax.tree_util.register_dataclass(SMPLModel, data_fields=_DATA_FIELDS, meta_fields=["parents"])


class SMPLOutput(NamedTuple):
    """Result of :func:`forward`.

    Attributes:
      vertices: (..., V, 3) posed vertices, metres.
      joints: (..., J, 3) posed joints (forward kinematics), metres.
      joint_transforms: (..., J, 4, 4) world transform of each joint's frame: rotation =
        accumulated global rotation, translation = the posed joint (``joints``).
    """

    vertices: Any
    joints: Any
    joint_transforms: Any


def stack_blend_directions(shapedirs: np.ndarray, posedirs: np.ndarray, v_template: np.ndarray) -> np.ndarray:
    """``SMPLModel.blend_directions`` from the official (V, 3, S), (V, 3, P) and (V, 3) layouts:
    (S + P + 1, 3 V), row k holding direction k (the last row the template) for every x
    coordinate, then every y, then every z."""
    stacked = np.concatenate([np.asarray(shapedirs), np.asarray(posedirs), np.asarray(v_template)[..., None]], axis=-1)
    return np.ascontiguousarray(np.transpose(stacked, (2, 1, 0)).reshape(stacked.shape[-1], -1))


# --------------------------------------------------------------------------------------
# Construction and validation
# --------------------------------------------------------------------------------------


def _fail(source: str, key: str, message: str):
    raise SMPLFileError(f"{source}: key '{key}': {message}")


def _dense(value, source: str, key: str) -> np.ndarray:
    if hasattr(value, "toarray") and callable(value.toarray):  # scipy sparse
        value = value.toarray()
    try:
        arr = np.asarray(value)
    except Exception as err:  # noqa: BLE001 - anything unconvertible is a format error
        _fail(source, key, f"cannot be read as an array ({type(value).__name__}: {err})")
    if arr.dtype == object:
        _fail(source, key, f"holds Python objects ({type(value).__name__}), not numbers")
    return arr


def _float_array(arrays, key, source, ndim, dtype) -> np.ndarray:
    arr = _dense(arrays[key], source, key)
    if arr.ndim != ndim:
        _fail(source, key, f"expected {ndim} dimensions, got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        _fail(source, key, f"expected numbers, got dtype {arr.dtype}")
    arr = arr.astype(dtype)
    if not np.all(np.isfinite(arr)):
        _fail(source, key, "contains NaN or infinite values")
    return arr


def _parents_from_kintree(kintree, source: str) -> tuple[int, ...]:
    arr = _dense(kintree, source, "kintree_table")
    if arr.ndim != 2 or arr.shape[0] != 2 or arr.shape[1] < 1:
        _fail(source, "kintree_table", f"expected shape (2, J), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.equal(np.mod(arr, 1), 0)):
            _fail(source, "kintree_table", "expected integer joint indices")
    first = arr[0].astype(np.int64)
    num_joints = arr.shape[1]
    parents = []
    for j, p in enumerate(first):
        p = int(p)
        if p in _ROOT_SENTINELS:
            p = -1
        elif not 0 <= p < num_joints:
            _fail(source, "kintree_table", f"parent {p} of joint {j} is out of range 0..{num_joints - 1}")
        parents.append(p)
    children = arr[1].astype(np.int64)
    if not np.array_equal(children, np.arange(num_joints)):
        _fail(source, "kintree_table", "second row must list the joints 0..J-1 in order")
    try:
        depth_levels(parents)
    except ValueError as err:
        _fail(source, "kintree_table", str(err))
    return tuple(parents)


def _toe_vertices(arrays, source, num_vertices, weights, parents) -> np.ndarray | None:
    if "toe_vertices" in arrays and arrays["toe_vertices"] is not None:
        idx = _dense(arrays["toe_vertices"], source, "toe_vertices")
        if idx.ndim != 2 or idx.shape[0] != 2 or idx.shape[1] < 1:
            _fail(source, "toe_vertices", f"expected shape (2, K) (left row, right row), got {idx.shape}")
        if not np.issubdtype(idx.dtype, np.integer):
            _fail(source, "toe_vertices", f"expected integer vertex indices, got dtype {idx.dtype}")
        if idx.min() < 0 or idx.max() >= num_vertices:
            _fail(source, "toe_vertices", f"vertex index out of range 0..{num_vertices - 1}")
        return idx.astype(np.int32)
    if num_vertices == _SMPL_NUM_VERTICES and tuple(parents) == SMPL_PARENTS:
        return np.asarray(SMPL_TOE_VERTICES, np.int32)
    if tuple(parents) == SMPL_PARENTS:
        # Unknown mesh with SMPL's skeleton: the vertices most strongly bound to each foot.
        k = min(_FALLBACK_TOE_VERTICES, num_vertices)
        left = np.argsort(-weights[:, 10], kind="stable")[:k]
        right = np.argsort(-weights[:, 11], kind="stable")[:k]
        return np.stack([left, right]).astype(np.int32)
    return None


def model_from_arrays(
    arrays: Mapping[str, Any],
    num_betas: int = 10,
    source: str = "<arrays>",
    dtype=np.float32,
) -> SMPLModel:
    """Build and validate an :class:`SMPLModel` from the official SMPL key names.

    Args:
      arrays: mapping with ``v_template`` (V, 3), ``shapedirs`` (V, 3, >= num_betas),
        ``posedirs`` (V, 3, 9 (J - 1)), ``J_regressor`` (J, V) dense or scipy-sparse,
        ``weights`` (V, J), ``f`` (F, 3), ``kintree_table`` (2, J) (root parent 4294967295
        or -1), and optionally ``toe_vertices`` (2, K) int (left row, right row). Other keys
        are ignored. For SMPL's 6890-vertex mesh the toe vertices default to
        ``skeletons.SMPL_TOE_VERTICES``; for other meshes with SMPL's skeleton to the
        ``8`` vertices most strongly bound to each foot joint.
      num_betas: shape components to keep (the first ``num_betas``); the file may hold more.
      source: name used in error messages (a file path).
      dtype: float dtype of the model arrays (float32 or float64).
    Returns:
      The model; float arrays are ``jnp`` arrays of ``dtype``.
    Raises:
      SMPLFileError: naming ``source`` and the offending key.
    """
    if not isinstance(arrays, Mapping):
        raise SMPLFileError(f"{source}: expected a mapping of SMPL arrays, got {type(arrays).__name__}")
    required = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "f", "kintree_table")
    missing = [k for k in required if k not in arrays]
    if missing:
        present = ", ".join(sorted(map(str, arrays.keys()))) or "none"
        raise SMPLFileError(f"{source}: missing key(s) {', '.join(missing)} (present: {present})")
    dtype = np.dtype(dtype)
    if not np.issubdtype(dtype, np.floating):
        raise SMPLFileError(f"{source}: dtype must be a float type, got {dtype}")
    if not isinstance(num_betas, (int, np.integer)) or num_betas < 1:
        raise SMPLFileError(f"{source}: num_betas must be a positive integer, got {num_betas!r}")

    parents = _parents_from_kintree(arrays["kintree_table"], source)
    num_joints = len(parents)

    v_template = _float_array(arrays, "v_template", source, 2, dtype)
    if v_template.shape[1] != 3 or v_template.shape[0] < 1:
        _fail(source, "v_template", f"expected shape (V, 3), got {v_template.shape}")
    num_vertices = v_template.shape[0]

    shapedirs = _float_array(arrays, "shapedirs", source, 3, dtype)
    if shapedirs.shape[:2] != (num_vertices, 3):
        _fail(source, "shapedirs", f"expected shape ({num_vertices}, 3, S), got {shapedirs.shape}")
    if shapedirs.shape[2] < num_betas:
        _fail(source, "shapedirs", f"has {shapedirs.shape[2]} shape components, {num_betas} were asked for")
    shapedirs = np.ascontiguousarray(shapedirs[:, :, :num_betas])

    num_pose = 9 * (num_joints - 1)
    posedirs = _float_array(arrays, "posedirs", source, 3, dtype)
    if posedirs.shape != (num_vertices, 3, num_pose):
        _fail(source, "posedirs", f"expected shape ({num_vertices}, 3, {num_pose}), got {posedirs.shape}")

    regressor = _float_array(arrays, "J_regressor", source, 2, dtype)
    if regressor.shape != (num_joints, num_vertices):
        _fail(source, "J_regressor", f"expected shape ({num_joints}, {num_vertices}), got {regressor.shape}")

    weights = _float_array(arrays, "weights", source, 2, dtype)
    if weights.shape != (num_vertices, num_joints):
        _fail(source, "weights", f"expected shape ({num_vertices}, {num_joints}), got {weights.shape}")
    if np.any(weights < 0):
        _fail(source, "weights", "has negative skinning weights")
    row_sums = weights.sum(axis=1)
    if not np.allclose(row_sums, 1.0, atol=1e-3):
        worst = int(np.argmax(np.abs(row_sums - 1.0)))
        _fail(source, "weights", f"rows must sum to 1 (vertex {worst} sums to {row_sums[worst]:.4g})")

    faces = _dense(arrays["f"], source, "f")
    if faces.ndim != 2 or faces.shape[1] != 3:
        _fail(source, "f", f"expected shape (F, 3), got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        if faces.size and not np.all(np.equal(np.mod(faces, 1), 0)):
            _fail(source, "f", f"expected integer vertex indices, got dtype {faces.dtype}")
    faces = faces.astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= num_vertices):
        _fail(source, "f", f"vertex index out of range 0..{num_vertices - 1}")
    faces = faces.astype(np.int32)

    toe_vertices = _toe_vertices(arrays, source, num_vertices, weights, parents)

    # Precompute in float64 so float32 models carry no extra rounding from the regression.
    reg64 = regressor.astype(np.float64)
    j_template = reg64 @ v_template.astype(np.float64)
    j_shapedirs = np.einsum("jv,vcs->jcs", reg64, shapedirs.astype(np.float64))

    return SMPLModel(
        blend_directions=jnp.asarray(stack_blend_directions(shapedirs, posedirs, v_template)),
        weights_by_joint=jnp.asarray(np.ascontiguousarray(weights.T)),
        v_template=jnp.asarray(v_template),
        shapedirs=jnp.asarray(shapedirs),
        posedirs=jnp.asarray(posedirs),
        J_regressor=jnp.asarray(regressor),
        weights=jnp.asarray(weights),
        faces=jnp.asarray(faces),
        J_template=jnp.asarray(j_template.astype(dtype)),
        J_shapedirs=jnp.asarray(j_shapedirs.astype(dtype)),
        toe_vertices=None if toe_vertices is None else jnp.asarray(toe_vertices),
        parents=parents,
    )
