"""Release files: trained networks in a compact, self-contained form for inference, and the model
sets shipped inside the package.

A release file is, like a checkpoint, a ``torch.save`` of a dict holding only tensors, containers,
numbers, strings and None, read with ``torch.load(weights_only=True)``. It keeps what inference
needs and nothing of the training run (no optimiser state, history or random-generator state).
Two kinds, told apart by ``kind``:

A pose network (:func:`export_pose_release`, from a ``pymeshpose train`` checkpoint):

    format           str, :data:`RELEASE_FORMAT`
    release_version  int, :data:`RELEASE_VERSION`
    kind             "pose"
    precision        "float16" or "float32": the dtype of the learned tensors in the file
    obj_id           int, BOP object id
    fingerprint      str, the key of the mesh hierarchy the network is built on
    config           dict, the training config (``TrainConfig.to_dict()``)
    model            dict, the state_dict: learned tensors (parameters, BatchNorm statistics) in
                     ``precision``; the constant geometry (canonical mesh, graph operators, diameter)
                     in float32 and the integer buffers as trained
    hierarchy        dict, :meth:`pymeshpose.geometry.hierarchy.MeshHierarchy.to_arrays` (tensors,
                     integers as int32): the network is rebuilt from it without decimating the mesh
    object           dict, the object model: mesh_included (bool; a file without the key has the
                     mesh), diameter (mm), symmetries_discrete (S, 4, 4) and symmetries_continuous
                     (as :class:`pymeshpose.data.objects.ObjectModel` has them), mesh_hash
                     (:meth:`ObjectModel.content_hash` of the full model the network was exported
                     with), and with mesh_included: vertices (V, 3) mm, model frame (float32 where
                     that is exact, as for the float PLY files of BOP, else float64), faces (F, 3)
                     int32, colors (V, 3) uint8 or None; no normals (an ObjectModel computes them
                     from the faces)
    detector         optional, a detector entry (below), when the checkpoint held one

A detector (:func:`export_detector_release`, from a detector file or a detector training checkpoint):

    format, release_version, precision   as above; kind "detector"
    detector         {"object_ids", "input_size" (width, height), "state_dict"} and optionally
                     "widths", "head_channels", "epoch": the entry that detector files
                     (``pymeshpose train --detector``'s ``detector.pt``) hold

Float16 keeps the learned tensors to 11 significant bits (relative error <= 2^-11); a tensor with a
value beyond float16's range (65504) stays float32. :func:`load_release` casts them back to float32
as they are loaded into the network. The mesh and the hierarchy give inference the same network,
convex hull (for the distance) and model (for pictures and metrics) as the training checkpoint and
the dataset's PLY did, so a release loads with no dataset on disk.

A release without the mesh (``export_pose_release(..., include_mesh=False)``, ``pymeshpose export
--no-mesh``: for files shipped in the repository, which must not copy a dataset's models) stores
no vertex, face or colour of the object's model, only its diameter, symmetries and mesh_hash. Its
object model is then the network's own output mesh, level 0 of the hierarchy (the model decimated
to ``mesh_vertices`` vertices, in mm, model frame; no colours), with the stored diameter and
symmetries: the network, its outputs and the score are the same, and R too; t differs because the
distance is lifted with that mesh's convex hull instead of the full model's (see
:meth:`pymeshpose.PoseEstimator.load`). A model given at load time (``objects=`` /
``models_dir=``) replaces it and must still have the recorded mesh_hash.

Shipped model sets: the folders under :data:`WEIGHTS_ROOT` (``pymeshpose/weights/<name>/``), each
holding release files ``obj_XXXXXX.pt`` (pose networks) and optionally ``detector.pt``;
:func:`resolve_checkpoints` turns a set's name into its files.
"""

from __future__ import annotations

import os
import pickle
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

from pymeshpose._io import atomic_write
from pymeshpose.data.objects import ObjectModel
from pymeshpose.geometry.hierarchy import MeshHierarchy
from pymeshpose.models.detector import CenterNetDetector
from pymeshpose.models.factory import NETWORK_FIELDS, build_hierarchy, network_from_hierarchy
from pymeshpose.models.posenet import MeshPoseNet

__all__ = [
    "CheckpointError",
    "DetectorRelease",
    "PoseRelease",
    "RELEASE_FORMAT",
    "RELEASE_VERSION",
    "WEIGHTS_ROOT",
    "build_detector",
    "export_detector_release",
    "export_pose_release",
    "is_release",
    "is_set_name",
    "load_release",
    "read_weights_file",
    "release_from_state",
    "resolve_checkpoints",
    "shipped_sets",
]

RELEASE_FORMAT = "pymeshpose.release"
RELEASE_VERSION = 1
#: The shipped model sets: one folder per set, named as :func:`resolve_checkpoints` takes it.
WEIGHTS_ROOT = Path(__file__).resolve().parents[1] / "weights"

_POSE_FILE = re.compile(r"obj_(\d{6})\.pt")
_DETECTOR_FILE = "detector.pt"
_FLOAT16_MAX = float(torch.finfo(torch.float16).max)
_BATCHNORMS = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d, nn.SyncBatchNorm)
_DETECTOR_OPTIONS = ("widths", "head_channels", "epoch")


class CheckpointError(Exception):
    """A checkpoint or release file that cannot be used: unreadable, truncated, unsafe, of another
    format, or of another run or object (the message names the file)."""


@dataclass(frozen=True, eq=False)
class PoseRelease:
    """A pose network's release file, loaded (:func:`load_release`).

    Attributes:
        path: the file.
        obj_id: the object.
        config: the training config dict.
        fingerprint: the key of the network's mesh hierarchy.
        network: the :class:`MeshPoseNet`, float32 weights, eval mode, not fused; on the CPU
            (:func:`load_release`: on its ``device``).
        hierarchy: its :class:`MeshHierarchy` (level 0: the output mesh).
        object: the object model stored in the file (mm, model frame); for a release without the
            mesh (``mesh_included`` False), the hierarchy's level-0 mesh with the stored diameter
            and symmetries, and no colours.
        mesh_hash: :meth:`ObjectModel.content_hash` of the full model the network was exported
            with (that of ``object`` only when the mesh is included).
        detector: a detector entry (float32 state_dict), or None.
        precision: "float16" or "float32", the learned tensors' dtype in the file.
        mesh_included: whether the file holds the object's full model.
    """

    path: Path
    obj_id: int
    config: dict
    fingerprint: str
    network: MeshPoseNet
    hierarchy: MeshHierarchy
    object: ObjectModel
    mesh_hash: str
    detector: dict | None
    precision: str
    mesh_included: bool


@dataclass(frozen=True, eq=False)
class DetectorRelease:
    """A detector's release file, loaded: ``detector`` is its entry with a float32 state_dict
    ({"object_ids", "input_size", "state_dict", ...}, what :func:`build_detector` takes)."""

    path: Path
    detector: dict
    precision: str


# -- reading --------------------------------------------------------------------------------------


def read_weights_file(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> Any:
    """``torch.load(path, weights_only=True)``: the content of a checkpoint or release file.

    Raises:
        CheckpointError: the file is missing, truncated or corrupt, or holds pickled objects
            (refused, never executed). The message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"{path}: refused, the file holds pickled objects that weights-only loading does not allow "
            f"(not a pymeshpose checkpoint, or an unsafe one): {_first_line(e)}"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as e:
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({_first_line(e)})") from None


def is_release(state: Any) -> bool:
    """Whether a file's content (:func:`read_weights_file`) is a release file (its format tag)."""
    return isinstance(state, Mapping) and state.get("format") == RELEASE_FORMAT


def load_release(path: str | os.PathLike, device: str | torch.device = "cpu") -> PoseRelease | DetectorRelease:
    """Reads a release file of either kind (module docstring).

    Args:
        path: the file.
        device: where the pose network (its weights cast to float32) is placed.

    Returns:
        A :class:`PoseRelease` (its network on ``device``) or a :class:`DetectorRelease`.

    Raises:
        CheckpointError: a missing, truncated, corrupt or unsafe file, a file that is not a release
            (e.g. a training checkpoint), another release version, or an incomplete or inconsistent
            release. The message names the file.
    """
    release = release_from_state(read_weights_file(path), path)
    if isinstance(release, PoseRelease):
        release.network.to(device)
    return release


def release_from_state(state: Any, path: str | os.PathLike) -> PoseRelease | DetectorRelease:
    """:func:`load_release` of a file already read (:func:`read_weights_file`, on the CPU)."""
    path = Path(path)
    if not is_release(state):
        raise CheckpointError(
            f"{path}: not a pymeshpose release file (no format {RELEASE_FORMAT!r}; a training checkpoint "
            "becomes one with 'pymeshpose export')"
        )
    version = state.get("release_version")
    if version != RELEASE_VERSION:
        raise CheckpointError(
            f"{path}: release format version {version!r}, this pymeshpose reads version {RELEASE_VERSION}"
        )
    kind = state.get("kind")
    if kind not in ("pose", "detector"):
        raise CheckpointError(f"{path}: release kind: expected 'pose' or 'detector', got {kind!r}")
    try:
        precision = str(state["precision"])
        if kind == "detector":
            entry = _float32_entry(state["detector"])
            build_detector(entry, path)
            return DetectorRelease(path=path, detector=entry, precision=precision)
        obj_id = int(state["obj_id"])
        hierarchy = MeshHierarchy.from_arrays(_unpack_arrays(state["hierarchy"]))
        mesh_included = bool(state["object"].get("mesh_included", True))
        model = _object_from_entry(state["object"], obj_id, hierarchy, path)
        mesh_hash = str(state["object"]["mesh_hash"])
        config = dict(state["config"])
        fingerprint = str(state["fingerprint"])
        weights = _float32(state["model"])
        detector = None if state.get("detector") is None else _float32_entry(state["detector"])
        if hierarchy.key != fingerprint:
            raise CheckpointError(
                f"{path}: the stored mesh hierarchy {hierarchy.key[:12]}... is not the one the "
                f"network was trained on ({fingerprint[:12]}...)"
            )
        if mesh_included and model.content_hash() != mesh_hash:
            raise CheckpointError(
                f"{path}: the stored mesh of object {obj_id} is corrupt (its hash differs from "
                "the one recorded at export)"
            )
        network = _network(hierarchy, model.diameter, config, weights, path)
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, IndexError, RuntimeError, AttributeError) as e:
        raise CheckpointError(
            f"{path}: incomplete or corrupt release file ({type(e).__name__}: {_first_line(e)})"
        ) from None
    return PoseRelease(
        path=path,
        obj_id=obj_id,
        config=config,
        fingerprint=fingerprint,
        network=network,
        hierarchy=hierarchy,
        object=model,
        mesh_hash=mesh_hash,
        detector=detector,
        precision=precision,
        mesh_included=mesh_included,
    )


def build_detector(entry: Mapping[str, Any], path: str | os.PathLike) -> CenterNetDetector:
    """The :class:`CenterNetDetector` of a detector entry (module docstring), its weights loaded (CPU,
    train mode, float32 parameters whatever the entry's dtype).

    Raises:
        CheckpointError: an entry without the architecture or with weights that do not fit it.
    """
    try:
        kwargs = {"object_ids": [int(i) for i in entry["object_ids"]], "input_size": tuple(entry["input_size"])}
        if "widths" in entry:
            kwargs["widths"] = tuple(entry["widths"])
        if "head_channels" in entry:
            kwargs["head_channels"] = int(entry["head_channels"])
        det = CenterNetDetector(**kwargs)
        det.load_state_dict(_float32(entry["state_dict"]))
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as e:
        raise CheckpointError(f"{path}: unusable 'detector' entry ({_first_line(e)})") from None
    return det


# -- writing --------------------------------------------------------------------------------------


def export_pose_release(
    checkpoint_path: str | os.PathLike,
    out_path: str | os.PathLike,
    *,
    models_dir: str | os.PathLike | None = None,
    half: bool = True,
    include_mesh: bool = True,
) -> Path:
    """Writes the release file of a pose network's training checkpoint, atomically.

    The object's model is read from ``models_dir`` (``obj_{obj_id:06d}.ply`` and models_info.json),
    or from ``<bop_root>/<dataset>/models`` of the checkpoint's config, and must be the mesh the
    network was trained on (its hierarchy's key is the checkpoint's fingerprint).

    Args:
        checkpoint_path: ``pymeshpose train``'s best.pt or last.pt.
        out_path: the release file to write.
        models_dir: a BOP models folder; None: the training dataset's.
        half: store the learned tensors as float16 (about half the size); False keeps float32,
            and the release then predicts exactly what the checkpoint does.
        include_mesh: store the object's full model (vertices, faces, colours). False stores only
            its diameter, symmetries and content hash (module docstring): for files shipped in
            the repository, which must not copy a dataset's models. The network's own mesh
            hierarchy is stored either way; level 0 is the model decimated to the config's
            ``mesh_vertices``, or the model itself (cleaned) when it has no more vertices.

    Returns:
        ``out_path`` as a Path.

    Raises:
        CheckpointError: an unreadable file, not a pose network's training checkpoint, another
            mesh than the one trained on, or weights that do not fit the network.
        FileNotFoundError: the object's model is not found (names the path).
    """
    path = Path(checkpoint_path)
    state = read_weights_file(path)
    if is_release(state):
        raise CheckpointError(f"{path}: already a release file")
    if not isinstance(state, Mapping):
        raise CheckpointError(f"{path}: not a pymeshpose checkpoint (a {type(state).__name__})")
    missing = [k for k in ("obj_id", "fingerprint", "config", "model") if k not in state]
    if missing:
        raise CheckpointError(f"{path}: not a pose network's training checkpoint (lacks {', '.join(missing)})")
    config = state["config"]
    if not isinstance(config, Mapping) or config.get("kind") == "detector":
        raise CheckpointError(
            f"{path}: a detector's training checkpoint; export it with export_detector_release "
            "('pymeshpose export --detector')"
        )
    lacking = [k for k in NETWORK_FIELDS if k not in config]
    if lacking:
        raise CheckpointError(f"{path}: the training config lacks {', '.join(lacking)}")
    obj_id = int(state["obj_id"])
    folder = (
        Path(models_dir)
        if models_dir is not None
        else Path(str(config.get("bop_root", "."))) / str(config.get("dataset", "")) / "models"
    )
    ply = folder / f"obj_{obj_id:06d}.ply"
    if not ply.is_file():
        raise FileNotFoundError(
            f"{path}: the model of object {obj_id} is not at {ply} (the training dataset's "
            "models folder); pass models_dir"
        )
    model = ObjectModel.from_bop(folder, obj_id)
    hierarchy = build_hierarchy(model, config)
    if state["fingerprint"] and hierarchy.key != state["fingerprint"]:
        raise CheckpointError(
            f"{path}: trained on mesh hierarchy {str(state['fingerprint'])[:12]}..., the model "
            f"of object {obj_id} at {ply} gives {hierarchy.key[:12]}... (another mesh or settings)"
        )
    network = _network(hierarchy, model.diameter, config, state["model"], path)
    payload = {
        **_header("pose", half),
        "obj_id": obj_id,
        "fingerprint": hierarchy.key,
        "config": dict(config),
        "model": _compact_weights(state["model"], network, half),
        "hierarchy": _pack_arrays(hierarchy.to_arrays()),
        "object": _object_entry(model, include_mesh),
    }
    if isinstance(state.get("detector"), Mapping):
        payload["detector"] = _detector_entry(state["detector"], path, half)
    atomic_write(out_path, lambda f: torch.save(payload, f), durable=True)
    return Path(out_path)


def export_detector_release(path: str | os.PathLike, out_path: str | os.PathLike, half: bool = True) -> Path:
    """Writes the release file of a detector, atomically.

    Args:
        path: a detector file (``{"detector": {...}}``, ``pymeshpose train --detector``'s
            RUN_DIR/detector.pt) or a detector training checkpoint (its best.pt / last.pt).
        out_path: the release file to write.
        half: store the learned tensors as float16; False keeps float32.

    Returns:
        ``out_path`` as a Path.

    Raises:
        CheckpointError: an unreadable file, neither kind of detector file, or weights that do not
            fit the detector.
    """
    path = Path(path)
    state = read_weights_file(path)
    if is_release(state):
        raise CheckpointError(f"{path}: already a release file")
    if not isinstance(state, Mapping):
        raise CheckpointError(f"{path}: not a pymeshpose detector file (a {type(state).__name__})")
    if isinstance(state.get("detector"), Mapping):
        entry = state["detector"]
    elif isinstance(state.get("config"), Mapping) and state["config"].get("kind") == "detector" and "model" in state:
        config = state["config"]
        lacking = [k for k in ("obj_ids", "input_width", "input_height") if k not in config]
        if lacking:
            raise CheckpointError(f"{path}: the detector's training config lacks {', '.join(lacking)}")
        entry = {
            "object_ids": list(config["obj_ids"]),
            "input_size": [config["input_width"], config["input_height"]],
            "state_dict": state["model"],
        }
        # the architecture, where the run chose one (configs before these options: the defaults)
        for key in ("widths", "head_channels"):
            if key in config:
                entry[key] = config[key]
        if "epoch" in state:
            entry["epoch"] = state["epoch"]
    else:
        raise CheckpointError(
            f"{path}: neither a detector file (no 'detector' entry) nor a detector's training checkpoint"
        )
    payload = {**_header("detector", half), "detector": _detector_entry(entry, path, half)}
    atomic_write(out_path, lambda f: torch.save(payload, f), durable=True)
    return Path(out_path)


# -- shipped model sets ---------------------------------------------------------------------------


def shipped_sets() -> list[str]:
    """The names of the model sets shipped in the package (folders under :data:`WEIGHTS_ROOT`), sorted."""
    if not WEIGHTS_ROOT.is_dir():
        return []
    return sorted(p.name for p in WEIGHTS_ROOT.iterdir() if p.is_dir() and not p.name.startswith((".", "_")))


def resolve_checkpoints(checkpoints) -> tuple[list[Path], Path | None]:
    """Checkpoint and release paths, with the names of shipped sets replaced by their files.

    A string that names no existing file or folder, and has neither a folder separator nor a file
    extension, is the name of a shipped set (``"lmo"``): its ``obj_XXXXXX.pt`` files, in object
    order, and its ``detector.pt``. Anything else is a path, used as it is.

    Args:
        checkpoints: a path or name, or several.

    Returns:
        (paths, detector): the files, and the detector of the (first) shipped set that has one, or None.

    Raises:
        ValueError: a name that no shipped set has (the message lists those there are), or a set
            with no release file.
    """
    items = [checkpoints] if isinstance(checkpoints, (str, os.PathLike)) else list(checkpoints)
    paths: list[Path] = []
    detector = None
    for item in items:
        if not is_set_name(item):
            paths.append(Path(item))
            continue
        available = shipped_sets()
        if item not in available:
            raise ValueError(
                f"checkpoints: {item!r} is neither a file nor a shipped model set; shipped sets: "
                f"{', '.join(available) if available else 'none'} (in {WEIGHTS_ROOT})"
            )
        folder = WEIGHTS_ROOT / item
        poses = sorted(p for p in folder.iterdir() if _POSE_FILE.fullmatch(p.name) and p.is_file())
        det = folder / _DETECTOR_FILE
        if not poses and not det.is_file():
            raise ValueError(
                f"checkpoints: the shipped model set {item!r} ({folder}) holds no release file "
                f"(obj_XXXXXX.pt or {_DETECTOR_FILE})"
            )
        paths.extend(poses)
        if detector is None and det.is_file():
            detector = det
    return paths, detector


def is_set_name(item) -> bool:
    """Whether ``item`` is read as a shipped set's name (:func:`resolve_checkpoints`' rule)."""
    if not isinstance(item, str) or not item or os.path.exists(item):
        return False
    return "/" not in item and os.sep not in item and not Path(item).suffix


# -- helpers --------------------------------------------------------------------------------------


def _header(kind: str, half: bool) -> dict[str, Any]:
    return {
        "format": RELEASE_FORMAT,
        "release_version": RELEASE_VERSION,
        "kind": kind,
        "precision": "float16" if half else "float32",
    }


def _network(hierarchy: MeshHierarchy, diameter: float, config: Mapping[str, Any], weights, path) -> MeshPoseNet:
    """The MeshPoseNet of ``hierarchy`` with ``weights`` loaded (what training built, float32, CPU, eval)."""
    try:
        net = network_from_hierarchy(hierarchy, diameter, config)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: the training config gives no network ({_first_line(e)})") from None
    try:
        net.load_state_dict(_float32(weights))
    except (RuntimeError, TypeError, AttributeError) as e:
        raise CheckpointError(f"{path}: the weights do not fit the network ({_first_line(e)})") from None
    return net.eval()


def _learned_names(module: nn.Module) -> set[str]:
    """State-dict names of a module's trained tensors: its parameters and BatchNorm running statistics."""
    names = {name for name, _ in module.named_parameters()}
    for prefix, m in module.named_modules():
        if isinstance(m, _BATCHNORMS) and m.track_running_stats:
            names.update(f"{prefix}.{b}" if prefix else b for b in ("running_mean", "running_var"))
    return names


def _compact_weights(weights: Mapping[str, torch.Tensor], module: nn.Module, half: bool) -> dict[str, torch.Tensor]:
    """The state_dict with its learned floating tensors in float16 (``half``); the rest as it is."""
    learned = _learned_names(module) if half else set()
    out = {}
    for name, t in weights.items():
        t = t.detach().cpu()
        # a value beyond float16's range would become inf: that tensor stays float32
        if name in learned and t.is_floating_point() and (t.numel() == 0 or float(t.abs().max()) <= _FLOAT16_MAX):
            t = t.to(torch.float16)
        out[name] = t.contiguous()
    return out


def _float32(weights: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.float() if torch.is_tensor(v) and v.dtype == torch.float16 else v for k, v in weights.items()}


def _float32_entry(entry: Mapping[str, Any]) -> dict[str, Any]:
    return {**entry, "state_dict": _float32(entry["state_dict"])}


def _detector_entry(entry: Mapping[str, Any], path, half: bool) -> dict[str, Any]:
    det = build_detector(entry, path)
    out = {
        "object_ids": [int(i) for i in entry["object_ids"]],
        "input_size": [int(s) for s in entry["input_size"]],
        "state_dict": _compact_weights(entry["state_dict"], det, half),
    }
    for key in _DETECTOR_OPTIONS:
        if key in entry:
            out[key] = [int(w) for w in entry[key]] if key == "widths" else int(entry[key])
    return out


def _object_entry(model: ObjectModel, include_mesh: bool) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "mesh_included": bool(include_mesh),
        "diameter": float(model.diameter),
        "symmetries_discrete": torch.from_numpy(np.array(model.symmetries_discrete, dtype=np.float64)),
        "symmetries_continuous": [
            {k: torch.from_numpy(np.array(a, dtype=np.float64)) for k, a in s.items()}
            for s in model.symmetries_continuous
        ],
        "mesh_hash": model.content_hash(),
    }
    if include_mesh:
        v = np.asarray(model.vertices, dtype=np.float64)
        v32 = v.astype(np.float32)
        exact = np.array_equal(v32.astype(np.float64), v)
        entry["vertices"] = torch.from_numpy(v32 if exact else v.copy())
        entry["faces"] = torch.from_numpy(_small_ints(np.asarray(model.faces)))
        entry["colors"] = None if model.colors is None else torch.from_numpy(np.array(model.colors, dtype=np.uint8))
    return entry


def _object_from_entry(entry: Mapping[str, Any], obj_id: int, hierarchy: MeshHierarchy, path: Path) -> ObjectModel:
    """The release's object model: the stored one, or (no mesh stored) the hierarchy's level 0 with the
    stored diameter and symmetries."""
    if entry.get("mesh_included", True):
        vertices = entry["vertices"].numpy().astype(np.float64)
        faces = entry["faces"].numpy().astype(np.int64)
        colors = None if entry["colors"] is None else entry["colors"].numpy()
        source = f"{path} (object {obj_id})"
    else:
        vertices = hierarchy.vertices[0].numpy().astype(np.float64)
        faces = hierarchy.faces[0].numpy().astype(np.int64)
        colors = None
        source = f"{path} (object {obj_id}, no mesh stored: the network's {len(vertices)}-vertex output mesh)"
    return ObjectModel(
        vertices,
        faces,
        colors=colors,
        obj_id=obj_id,
        diameter=float(entry["diameter"]),
        symmetries_discrete=entry["symmetries_discrete"].numpy(),
        symmetries_continuous=[{k: a.numpy() for k, a in s.items()} for s in entry["symmetries_continuous"]],
        source=source,
        repair=False,
    )


def _small_ints(a: np.ndarray) -> np.ndarray:
    """An integer array as int32 when its values fit (indices), else as it is."""
    if (
        a.size
        and np.issubdtype(a.dtype, np.integer)
        and np.iinfo(np.int32).min <= a.min()
        and a.max() <= np.iinfo(np.int32).max
    ):
        return a.astype(np.int32)
    return np.ascontiguousarray(a)


def _pack_arrays(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Named numpy arrays as weights-only values: 0-d arrays as str / int / float, others as tensors."""
    out: dict[str, Any] = {}
    for name, a in arrays.items():
        if a.ndim == 0:
            out[name] = str(a) if a.dtype.kind == "U" else a.item()
        else:
            out[name] = torch.from_numpy(_small_ints(a) if a.dtype.kind in "iu" else np.ascontiguousarray(a))
    return out


def _unpack_arrays(packed: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Inverse of :func:`_pack_arrays` (integers back to int64)."""
    out = {}
    for name, value in packed.items():
        if torch.is_tensor(value):
            a = value.numpy()
            out[name] = a.astype(np.int64) if a.dtype.kind in "iu" else a
        else:
            out[name] = np.array(value)
    return out


def _first_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return lines[0] if lines else type(e).__name__
