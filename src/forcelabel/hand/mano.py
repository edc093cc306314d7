"""The user's own MANO model, loaded without chumpy.

MANO's model files (``MANO_RIGHT.pkl``, ``MANO_LEFT.pkl``) are under a
non-redistribution licence: forcelabel never ships them nor anything computed from them;
``hand.mano_path`` points at the user's own copy (docs/method.md 1).

The files are Python 2 pickles holding numpy arrays, a ``scipy.sparse`` joint regressor
and chumpy objects (``shapedirs``, sometimes others). :func:`load_mano` reads them with a
restricted unpickler that maps every ``chumpy.*`` class to a stand-in capturing its
pickled state (a chumpy ``Ch`` keeps its value under ``'x'``) and turns it into a plain
``np.ndarray``; only numpy, scipy.sparse and chumpy classes may appear in the file.

Pose convention: ``hand_pose`` is the FULL joint rotation (as smplx with
``flat_hand_mean=True``): the zero pose is MANO's flat template hand, ``v_template``.
Poses stored the other way (smplx's default ``flat_hand_mean=False``, where the model
adds ``hands_mean`` itself) convert with ``full = pose + hand.hands_mean``, or load with
``flat_hand_mean=False`` to have the mean added for you.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import torch

from forcelabel.hand.kinematics import (
    HandModel,
    _np_pose,
    batch_pose,
    forward_kinematics,
    pose_feature,
    skin_lbs,
)
from forcelabel.hand.parts import N_PARTS, PARENTS, PosedHand

MANO_FILES = {"right": "MANO_RIGHT.pkl", "left": "MANO_LEFT.pkl"}


class ManoHand(HandModel):
    """A MANO hand (linear blend skinning with shape and pose blend shapes).

    Attributes (float64 unless said otherwise; metres, radians):
        v_template: (778, 3) the template (= ``rest_vertices``).
        faces: (1538, 3) int64.
        weights: (778, 16) skinning weights.
        J_regressor: (16, 778) dense joint regressor.
        shapedirs: (778, 3, S) shape blend shapes (S = 10 betas).
        posedirs: (778, 3, 135) pose blend shapes.
        hands_components: (45, 45) pose PCA basis; hands_mean: (45,) mean pose.
        rest_joints: (16, 3) joints of the template (zero betas).
        part_labels: (778,) int64 = argmax of ``weights`` per vertex.
        face_labels: (1538,) int64 = the part with the largest weight summed over the
            face's three vertices.
        is_right: whether this is the right-hand model.
        flat_hand_mean: True: ``hand_pose`` is the full pose (zero = flat template);
            False: ``hands_mean`` is added to every ``hand_pose`` given.
    """

    def __init__(self, params: dict, is_right: bool = True, flat_hand_mean: bool = True):
        def arr(key: str, ndim: int) -> np.ndarray:
            if key not in params:
                raise ValueError(f"MANO model: missing {key!r}")
            value = _dense(params[key])
            if value.ndim != ndim:
                raise ValueError(f"MANO model: {key} has shape {value.shape}")
            return value

        self.v_template = _frozen(arr("v_template", 2).astype(np.float64))
        n_v = self.v_template.shape[0]
        self.faces = _frozen(arr("f", 2).astype(np.int64))
        self.weights = _frozen(arr("weights", 2).astype(np.float64))
        self.J_regressor = _frozen(arr("J_regressor", 2).astype(np.float64))
        self.shapedirs = _frozen(arr("shapedirs", 3).astype(np.float64))
        self.posedirs = _frozen(arr("posedirs", 3).astype(np.float64))
        n_hp = 3 * (N_PARTS - 1)
        self.hands_components = _frozen(
            _dense(params.get("hands_components", np.eye(n_hp))).astype(np.float64)
        )
        self.hands_mean = _frozen(
            _dense(params.get("hands_mean", np.zeros(n_hp))).astype(np.float64).reshape(-1)
        )
        checks = {
            "v_template": (self.v_template.shape, (n_v, 3)),
            "f": (self.faces.shape[1:], (3,)),
            "weights": (self.weights.shape, (n_v, N_PARTS)),
            "J_regressor": (self.J_regressor.shape, (N_PARTS, n_v)),
            "shapedirs": (self.shapedirs.shape[:2], (n_v, 3)),
            "posedirs": (self.posedirs.shape, (n_v, 3, 9 * (N_PARTS - 1))),
            "hands_mean": (self.hands_mean.shape, (n_hp,)),
        }
        for key, (got, want) in checks.items():
            if tuple(got) != want:
                raise ValueError(f"MANO model: {key} has shape {got}, expected {want}")
        if self.faces.min() < 0 or self.faces.max() >= n_v:
            raise ValueError("MANO model: face indices outside the vertices")
        if "kintree_table" in params:
            kin = _dense(params["kintree_table"]).astype(np.int64)
            parents = tuple(int(p) if 0 <= p < N_PARTS else -1 for p in kin[0])
            if parents != PARENTS:
                raise ValueError(f"MANO model: kintree_table parents {parents} are not MANO's")
        self.is_right = bool(is_right)
        self.flat_hand_mean = bool(flat_hand_mean)
        self.n_betas = int(self.shapedirs.shape[2])
        self.rest_vertices = self.v_template
        self.rest_joints = _frozen(self.J_regressor @ self.v_template)
        self.part_labels = _frozen(np.argmax(self.weights, axis=1).astype(np.int64))
        self.face_labels = _frozen(
            np.argmax(self.weights[self.faces].sum(axis=1), axis=1).astype(np.int64)
        )

    def forward_torch(
        self,
        global_orient: torch.Tensor,
        hand_pose: torch.Tensor,
        transl: torch.Tensor,
        betas: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Differentiable MANO: shape and pose blend shapes, then LBS.

        Args:
            global_orient: (B, 3) rad; hand_pose: (B, 15, 3) or (B, 45) rad (full pose,
                or relative to ``hands_mean`` if ``flat_hand_mean`` is False); transl:
                (B, 3) m; betas: (B, n <= S) shape coefficients or None (zeros).

        Returns:
            vertices (B, 778, 3) m and joints (B, 16, 3) m, in the input's dtype.
        """
        global_orient, hand_pose, transl = batch_pose(global_orient, hand_pose, transl)
        if not self.flat_hand_mean:
            hand_pose = hand_pose + self._tensor("hands_mean", global_orient).reshape(15, 3)
        v = self._tensor("v_template", global_orient)[None]
        if betas is not None:
            betas = betas.reshape(global_orient.shape[0], -1)
            n = betas.shape[1]
            if n > self.n_betas:
                raise ValueError(f"{n} betas given, the model has {self.n_betas}")
            dirs = self._tensor("shapedirs", global_orient)[..., :n]
            v = v + torch.einsum("vcl,bl->bvc", dirs, betas.to(global_orient.dtype))
        joints_rest = torch.einsum("jv,bvc->bjc", self._tensor("J_regressor", global_orient), v)
        offsets = torch.einsum(
            "vcp,bp->bvc", self._tensor("posedirs", global_orient), pose_feature(hand_pose)
        )
        joints, transforms = forward_kinematics(global_orient, hand_pose, transl, joints_rest)
        verts = skin_lbs(v + offsets, self._tensor("weights", global_orient), transforms)
        return verts, joints

    def pose(self, global_orient=None, hand_pose=None, transl=None, betas=None) -> PosedHand:
        """Pose the hand (numpy float64); as :meth:`HandModel.pose`, plus ``betas``
        (n <= 10,) shape coefficients (default zeros)."""
        if betas is None:
            return super().pose(global_orient, hand_pose, transl)
        go, hp, tr = _np_pose(global_orient, hand_pose, transl)
        b = np.asarray(betas, dtype=np.float64).reshape(1, -1)
        with torch.no_grad():
            verts, joints = self.forward_torch(
                torch.from_numpy(go)[None],
                torch.from_numpy(hp)[None],
                torch.from_numpy(tr)[None],
                torch.from_numpy(b),
            )
        return PosedHand(
            vertices=np.ascontiguousarray(verts[0].numpy()),
            faces=self.faces.copy(),
            part_labels=self.part_labels.copy(),
            joints=np.ascontiguousarray(joints[0].numpy()),
            face_labels=self.face_labels.copy(),
        )

    def replace(self, **arrays: np.ndarray) -> "ManoHand":
        """A copy with some model arrays replaced (``v_template``, ``shapedirs``), the
        arrays that follow from them (rest joints) recomputed. Shapes must not change.

        A per-subject template (GRAB's ``vtemp``: the subject's hand in MANO's topology,
        metres) replaces ``v_template``; the joints are then regressed from it."""
        unknown = set(arrays) - {"v_template", "shapedirs"}
        if unknown:
            raise ValueError(f"ManoHand.replace: cannot replace {sorted(unknown)}")
        out = object.__new__(ManoHand)
        out.__dict__.update({k: v for k, v in self.__dict__.items() if k != "_tensor_cache"})
        for key, value in arrays.items():
            value = _frozen(np.asarray(value, dtype=np.float64))
            have = getattr(self, key).shape
            if value.shape != have:
                raise ValueError(f"MANO model: a {key} of shape {value.shape}, the model's is {have}")
            setattr(out, key, value)
        out.rest_vertices = out.v_template
        out.rest_joints = _frozen(out.J_regressor @ out.v_template)
        return out

    def rest_root(self, betas: np.ndarray | None = None) -> np.ndarray:
        """The root joint (the wrist, joint 0) of the shaped rest hand (3,) m: the point
        ``global_orient`` turns the hand about; ``betas`` (n <= S,) or None (zeros)."""
        v = self.v_template
        if betas is not None and len(betas):
            b = np.asarray(betas, dtype=np.float64).reshape(-1)
            if len(b) > self.n_betas:
                raise ValueError(f"{len(b)} betas given, the model has {self.n_betas}")
            v = v + self.shapedirs[..., : len(b)] @ b
        return self.J_regressor[0] @ v

    def pose_from_pca(self, coeffs: np.ndarray) -> np.ndarray:
        """``hand_pose`` (15, 3) rad from n <= 45 PCA coefficients (``hands_components``
        rows), in this model's convention (the mean is added iff flat_hand_mean)."""
        c = np.asarray(coeffs, dtype=np.float64).reshape(-1)
        pose = c @ self.hands_components[: len(c)]
        if self.flat_hand_mean:
            pose = pose + self.hands_mean
        return pose.reshape(15, 3)


def load_mano(
    path: str | Path, side: str | None = None, flat_hand_mean: bool = True
) -> ManoHand:
    """Load the user's MANO model without chumpy.

    Args:
        path: a ``MANO_*.pkl`` file, or a folder holding ``MANO_RIGHT.pkl`` /
            ``MANO_LEFT.pkl``.
        side: ``"right"`` or ``"left"``; default: from the file name (a name holding
            ``LEFT`` is the left hand), or ``"right"`` for a folder.
        flat_hand_mean: see :class:`ManoHand` (default True: full poses).
    """
    path = Path(path).expanduser()
    if side is not None and side not in MANO_FILES:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    if path.is_dir():
        side = side or "right"
        path = path / MANO_FILES[side]
    elif side is None:
        side = "left" if "LEFT" in path.name.upper() else "right"
    if not path.is_file():
        raise FileNotFoundError(f"MANO model file not found: {path}")
    with open(path, "rb") as fh:
        params = _ManoUnpickler(fh).load()
    if not isinstance(params, dict):
        raise ValueError(f"{path}: not a MANO model (a pickled dict)")
    params = {str(k): _plain(v) for k, v in params.items()}
    return ManoHand(params, is_right=(side == "right"), flat_hand_mean=flat_hand_mean)


def left_shapedirs_fixed(left: ManoHand, right: ManoHand) -> ManoHand | None:
    """The community's fix of MANO_LEFT.pkl's shape blend shapes, or None if not needed.

    The left model's ``shapedirs`` are known to hold the x component of the right
    model's with the wrong sign (smplx issue 48; the fix of manopth, HaMeR, ARCTIC):
    a left hand's betas then widen it where they should mirror the right hand's
    change. The left model is the mirror image of the right (x -> -x), so its x
    components should be the right's negated: when they lie nearer the right's own
    than their negation (summed absolute difference), they are negated here.
    Returns the fixed left model, or None when its x components are already mirrored.
    """
    lx, rx = left.shapedirs[:, 0, :], right.shapedirs[:, 0, :]
    if lx.shape != rx.shape:
        raise ValueError(f"MANO models: left shapedirs {left.shapedirs.shape}, right {right.shapedirs.shape}")
    if not np.abs(lx - rx).sum() < np.abs(lx + rx).sum():
        return None
    shapedirs = np.array(left.shapedirs)
    shapedirs[:, 0, :] *= -1.0
    return left.replace(shapedirs=shapedirs)


# --- chumpy-free unpickling ---------------------------------------------------------


class _ChumpyStandIn:
    """Stands in for any chumpy class: keeps the pickled state, nothing else."""

    chumpy_class = "chumpy"

    def __new__(cls, *args, **kwargs):
        return object.__new__(cls)

    def __init__(self, *args, **kwargs):
        pass

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:  # (dict, slots)
            merged = dict(state[0] or {})
            merged.update(state[1] or {})
            state = merged
        self.state = state

    def to_array(self) -> np.ndarray:
        state = getattr(self, "state", None)
        if not isinstance(state, dict) or "x" not in state:
            raise ValueError(
                f"MANO model: a {self.chumpy_class} object without a stored value 'x'"
            )
        return np.asarray(_plain(state["x"]), dtype=np.float64)


_STAND_INS: dict[str, type] = {}
_BUILTINS = {"object", "set", "frozenset", "dict", "list", "tuple", "int", "float",
             "complex", "bool", "str", "bytes", "bytearray", "slice"}  # fmt: skip
_NUMPY_NAMES = {"_reconstruct", "ndarray", "dtype", "scalar", "_frombuffer"}


class _ManoUnpickler(pickle.Unpickler):
    """Unpickles MANO files: chumpy -> stand-ins; only numpy, scipy.sparse allowed."""

    def __init__(self, fh):
        super().__init__(fh, encoding="latin1")

    def find_class(self, module: str, name: str):
        if module == "chumpy" or module.startswith("chumpy."):
            key = f"{module}.{name}"
            if key not in _STAND_INS:
                _STAND_INS[key] = type(name, (_ChumpyStandIn,), {"chumpy_class": key})
            return _STAND_INS[key]
        if module.startswith("scipy.sparse"):
            import scipy.sparse

            cls = getattr(scipy.sparse, name, None)
            if isinstance(cls, type) and (
                issubclass(cls, scipy.sparse.spmatrix)
                or issubclass(cls, getattr(scipy.sparse, "sparray", scipy.sparse.spmatrix))
            ):
                return cls
        if (module == "numpy" or module.startswith("numpy.")) and name in _NUMPY_NAMES:
            if module.startswith("numpy.core"):
                module = "numpy._core" + module[len("numpy.core"):]
            return super().find_class(module, name)
        if module in ("copy_reg", "copyreg") and name in ("_reconstructor", "__newobj__"):
            return super().find_class(module, name)
        if module in ("__builtin__", "builtins") and name in _BUILTINS:
            return super().find_class(module, name)
        if module == "_codecs" and name == "encode":
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"MANO model: refusing to load {module}.{name}")


def _plain(value):
    """Chumpy stand-ins -> np.ndarray (recursively in dicts / lists); others unchanged."""
    if isinstance(value, _ChumpyStandIn):
        return value.to_array()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    return value


def _dense(value) -> np.ndarray:
    """A scipy.sparse matrix or array-like -> dense np.ndarray."""
    if hasattr(value, "toarray"):
        return np.asarray(value.toarray())
    return np.asarray(value)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr
