"""Stage 0 (the dataset): which kind of dataset the ``dataset`` setting names, so that the
workflow picks rule ``demo``, ``import_dataset`` or none before ``prepare_manifest``."""

from __future__ import annotations

from pathlib import Path


def dataset_kind(dataset: str) -> str:
    """What ``dataset`` (the setting) names: ``demo``, ``manifest`` (a TSV or Parquet
    file), ``grab`` (a GRAB root: a folder with ``grab/s*/*.npz``, or the ``grab``
    folder itself), ``ho3d`` (an HO-3D root: ``train/<sequence>/meta/*.pkl``) or ``dexycb``
    (a DexYCB root: ``<subject>/<sequence>/pose.npz`` beside ``calibration/``).

    Raises ValueError for a folder that is neither.
    """
    if dataset == "demo":
        return "demo"
    path = Path(dataset).expanduser()
    if not path.is_dir():
        return "manifest"
    from forcelabel.datasets.arctic import is_arctic_root
    from forcelabel.datasets.dexycb import is_dexycb_root
    from forcelabel.datasets.grab import is_grab_root
    from forcelabel.datasets.ho3d import is_ho3d_root
    from forcelabel.datasets.oakink import is_oakink_root

    if is_grab_root(path):
        return "grab"
    if is_ho3d_root(path):
        return "ho3d"
    if is_dexycb_root(path):
        return "dexycb"
    if is_oakink_root(path):
        return "oakink"
    if is_arctic_root(path):
        return "arctic"
    raise ValueError(
        f"dataset {dataset}: a folder that is neither a GRAB root (grab/s*/*.npz beside tools/), an "
        "HO-3D root (train/<sequence>/meta/*.pkl), a DexYCB root (<subject>/<sequence>/pose.npz beside "
        "calibration/), an OakInk root (shape/oakink_shape_v2/, shape/metaV2/) nor an ARCTIC root "
        "(raw_seqs/, meta/object_vtemplates/); name a manifest file, a GRAB, HO-3D, DexYCB, OakInk or ARCTIC root, "
        "or demo"
    )
