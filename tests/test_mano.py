"""Loading MANO without chumpy, on SYNTHETIC model files (random arrays of MANO's
structure and shapes; no MANO data is used or shipped)."""

from __future__ import annotations

import collections
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import torch
from scipy.spatial.transform import Rotation

from forcelabel.config import default_settings
from forcelabel.hand import PARENTS, make_hand
from forcelabel.hand.export import export_hand
from forcelabel.hand.mano import ManoHand, load_mano

N_V, N_F = 778, 1538


class Ch:
    """A fake chumpy ``Ch``: pickled as ``chumpy.ch.Ch`` with chumpy's state layout."""

    def __init__(self, x):
        self.x = np.asarray(x, dtype=np.float64)
        self._dirty_vars = set()
        self._itr = None
        self._depends_on_deps = {}
        self._make_dense = False
        self._make_sparse = False


Ch.__module__ = "chumpy.ch"


def _synthetic_params(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    weights = rng.random((N_V, 16)) + 1e-3
    weights /= weights.sum(axis=1, keepdims=True)
    faces = np.stack([rng.choice(N_V, 3, replace=False) for _ in range(N_F)]).astype(np.uint32)
    reg = np.zeros((16, N_V))
    for j in range(16):
        cols = rng.choice(N_V, 20, replace=False)
        w = rng.random(20)
        reg[j, cols] = w / w.sum()
    root = np.iinfo(np.uint32).max  # MANO stores the root's parent as 2**32 - 1
    kintree = np.array([[root if p < 0 else p for p in PARENTS], list(range(16))], dtype=np.int64)
    return {
        "v_template": rng.normal(scale=0.03, size=(N_V, 3)),
        "f": faces,
        "weights": weights,
        "kintree_table": kintree,
        "J_regressor": scipy.sparse.csc_matrix(reg),
        "shapedirs": Ch(rng.normal(scale=1e-3, size=(N_V, 3, 10))),
        "posedirs": Ch(rng.normal(scale=1e-3, size=(N_V, 3, 135))),
        "hands_components": rng.normal(size=(45, 45)),
        "hands_mean": rng.normal(scale=0.2, size=45),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


@pytest.fixture(scope="module")
def mano_dir(tmp_path_factory) -> Path:
    """A folder with synthetic MANO_RIGHT.pkl / MANO_LEFT.pkl pickled like chumpy's
    (protocol 2, as Python 2's cPickle wrote them, and protocol 0 for the left file:
    chumpy objects then come through ``copy_reg._reconstructor``)."""
    folder = tmp_path_factory.mktemp("mano")
    chumpy = types.ModuleType("chumpy")
    chumpy_ch = types.ModuleType("chumpy.ch")
    chumpy_ch.Ch = Ch
    chumpy.ch = chumpy_ch
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = chumpy, chumpy_ch
    try:
        for seed, name, protocol in ((0, "MANO_RIGHT.pkl", 2), (1, "MANO_LEFT.pkl", 0)):
            data = pickle.dumps(_synthetic_params(seed), protocol=protocol)
            assert b"chumpy.ch" in data and b"scipy.sparse" in data
            if protocol == 0:  # the module names of the Python 2 era, as MANO has them
                assert b"copy_reg\n_reconstructor" in data
                renames = (
                    (b"numpy._core.", b"numpy.core."),
                    (b"scipy.sparse._csc\n", b"scipy.sparse.csc\n"),
                )
                for new, old in renames:
                    assert new in data
                    data = data.replace(new, old)
            (folder / name).write_bytes(data)
    finally:
        for k, v in saved.items():  # remove the fake chumpy again
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return folder


@pytest.fixture
def no_chumpy(monkeypatch):
    """Make ``import chumpy`` fail while loading (even if it were installed)."""
    monkeypatch.setitem(sys.modules, "chumpy", None)
    monkeypatch.setitem(sys.modules, "chumpy.ch", None)
    with pytest.raises(ImportError):
        import chumpy  # noqa: F401


@pytest.fixture
def right(mano_dir, no_chumpy) -> ManoHand:
    return load_mano(mano_dir)


def _reference_mano(params, go, hp, tr, betas):
    """Straightforward numpy MANO (full pose): blend shapes, FK loop, LBS."""
    v = params["v_template"] + params["shapedirs"].x @ betas
    joints = params["J_regressor"].toarray() @ v
    rots = Rotation.from_rotvec(np.vstack((go, hp))).as_matrix()
    feat = (rots[1:] - np.eye(3)).reshape(-1)
    v = v + params["posedirs"].x @ feat
    g = np.zeros((16, 4, 4))
    for j in range(16):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        p = PARENTS[j]
        local[:3, 3] = joints[j] - (joints[p] if p >= 0 else 0.0)
        g[j] = local if p < 0 else g[p] @ local
    a = g.copy()
    a[:, :3, 3] -= np.einsum("kij,kj->ki", g[:, :3, :3], joints)
    t = np.einsum("vk,kij->vij", params["weights"], a)
    out = np.einsum("vij,vj->vi", t[:, :3, :3], v) + t[:, :3, 3]
    return out + tr, g[:, :3, 3] + tr


def test_loads_without_chumpy(right):
    params = _synthetic_params(0)
    assert "chumpy" not in {type(v).__module__ for v in vars(right).values()}
    assert right.is_right
    assert right.v_template.shape == (778, 3) and right.v_template.dtype == np.float64
    assert right.faces.shape == (1538, 3) and right.faces.dtype == np.int64
    assert right.weights.shape == (778, 16)
    assert right.J_regressor.shape == (16, 778) and isinstance(right.J_regressor, np.ndarray)
    assert right.shapedirs.shape == (778, 3, 10) and isinstance(right.shapedirs, np.ndarray)
    assert right.posedirs.shape == (778, 3, 135)
    assert right.hands_components.shape == (45, 45) and right.hands_mean.shape == (45,)
    assert np.array_equal(right.shapedirs, params["shapedirs"].x)
    assert np.array_equal(right.J_regressor, params["J_regressor"].toarray())
    assert np.array_equal(right.part_labels, np.argmax(params["weights"], axis=1))
    assert right.part_labels.dtype == np.int64
    assert np.allclose(right.rest_joints, params["J_regressor"].toarray() @ params["v_template"])


def test_zero_pose_is_the_template(right, mano_dir, no_chumpy):
    params = _synthetic_params(0)
    posed = right.pose()
    assert np.allclose(posed.vertices, params["v_template"], atol=1e-12)
    assert np.allclose(posed.joints, right.rest_joints, atol=1e-12)
    assert posed.vertices.shape == (778, 3) and np.array_equal(posed.faces, right.faces)
    # smplx's flat_hand_mean=False convention: the model adds hands_mean itself.
    mean_hand = load_mano(mano_dir, flat_hand_mean=False)
    mean = mean_hand.hands_mean.reshape(15, 3)
    assert np.allclose(mean_hand.pose(hand_pose=-mean).vertices, params["v_template"], atol=1e-12)
    assert np.allclose(mean_hand.pose().vertices, right.pose(hand_pose=mean).vertices, atol=1e-12)
    assert not np.allclose(mean_hand.pose().vertices, params["v_template"], atol=1e-4)
    # PCA poses: zero coefficients = the mean pose in both conventions
    assert np.allclose(right.pose_from_pca(np.zeros(6)), mean)
    assert np.allclose(mean_hand.pose_from_pca(np.zeros(6)), 0.0)


def test_lbs_matches_reference(right):
    params = _synthetic_params(0)
    rng = np.random.default_rng(4)
    go, hp = rng.normal(scale=0.5, size=3), rng.normal(scale=0.4, size=(15, 3))
    tr = rng.normal(size=3)
    betas = rng.normal(size=10)
    want_v, want_j = _reference_mano(params, go, hp, tr, betas)
    got = right.pose(go, hp, tr, betas=betas)
    assert np.allclose(got.vertices, want_v, atol=1e-12)
    assert np.allclose(got.joints, want_j, atol=1e-12)
    # zero betas by default
    want_v, _ = _reference_mano(params, go, hp, tr, np.zeros(10))
    assert np.allclose(right.pose(go, hp.reshape(45), tr).vertices, want_v, atol=1e-12)


def test_global_orient_rotates_about_wrist(right):
    go, tr = np.array([0.4, -0.2, 0.9]), np.array([0.1, 0.2, -0.3])
    r = Rotation.from_rotvec(go).as_matrix()
    j0 = right.rest_joints[0]
    want = (right.v_template - j0) @ r.T + j0 + tr
    assert np.allclose(right.pose(go, None, tr).vertices, want, atol=1e-12)


def test_gradients_flow(right):
    go = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    hp = torch.zeros(1, 45, dtype=torch.float64, requires_grad=True)
    tr = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    betas = torch.zeros(1, 10, dtype=torch.float64, requires_grad=True)
    verts, joints = right.forward_torch(go, hp, tr, betas)
    assert verts.shape == (1, 778, 3) and joints.shape == (1, 16, 3)
    w = torch.from_numpy(np.random.default_rng(0).normal(size=(778, 3)))
    ((verts[0] * w).sum() + joints.sum()).backward()
    for g in (go.grad, hp.grad, tr.grad, betas.grad):
        assert torch.isfinite(g).all() and g.abs().max() > 0
    v32, _ = right.forward_torch(go.detach().float(), hp.detach().float(), tr.detach().float())
    assert v32.dtype == torch.float32
    assert np.allclose(v32[0].numpy(), right.v_template, atol=1e-6)


def test_left_file_loads_too(mano_dir, no_chumpy):
    left = load_mano(mano_dir, side="left")
    assert not left.is_right
    assert np.array_equal(left.v_template, _synthetic_params(1)["v_template"])
    by_file = load_mano(mano_dir / "MANO_LEFT.pkl")
    assert not by_file.is_right and np.array_equal(by_file.v_template, left.v_template)
    assert load_mano(mano_dir / "MANO_RIGHT.pkl").is_right
    assert np.array_equal(left.part_labels, np.argmax(_synthetic_params(1)["weights"], axis=1))
    with pytest.raises(FileNotFoundError):
        load_mano(mano_dir / "missing")
    with pytest.raises(ValueError):
        load_mano(mano_dir, side="middle")


def test_make_hand_and_export_with_mano(mano_dir, no_chumpy, tmp_path):
    settings = default_settings().updated({"hand": {"model": "mano", "mano_path": str(mano_dir)}})
    hand = make_hand(settings)
    assert isinstance(hand, ManoHand) and hand.is_right
    out, labels = export_hand(tmp_path / "mano.ply", settings)
    lab = np.load(labels)
    assert len(lab) == 778 and np.array_equal(lab, hand.part_labels)
    meshes = hand.pose().part_meshes()
    assert len(meshes) == 16 and sum(len(m.faces) for m in meshes) == 1538


def test_refuses_other_classes(tmp_path):
    bad = tmp_path / "MANO_RIGHT.pkl"
    bad.write_bytes(pickle.dumps({"v_template": collections.OrderedDict()}, protocol=2))
    with pytest.raises(pickle.UnpicklingError):
        load_mano(bad)


def test_bad_shapes_are_reported(tmp_path):
    params = _synthetic_params(0)
    params["shapedirs"], params["posedirs"] = params["shapedirs"].x, params["posedirs"].x
    params["weights"] = params["weights"][:, :15]
    path = tmp_path / "MANO_RIGHT.pkl"
    path.write_bytes(pickle.dumps(params, protocol=2))
    with pytest.raises(ValueError, match="weights"):
        load_mano(path)
