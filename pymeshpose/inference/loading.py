"""Reading pose networks and detectors from checkpoints, release files and shipped model sets."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import torch

from pymeshpose.data.objects import ObjectModel
from pymeshpose.models import release as rel
from pymeshpose.models.checkpoint import CheckpointError, check_checkpoint
from pymeshpose.models.factory import NETWORK_FIELDS, build_network, roi_pad

__all__ = ["level0_faces", "load_networks"]


def load_networks(checkpoints, objects, models_dir, detector, device: str, fuse: bool):
    """:meth:`PoseEstimator.load`'s reading of the files: (networks, models, detector or None, the
    output meshes' faces, the ROI pads), each dict by obj_id."""

    paths, shipped_detector = rel.resolve_checkpoints(checkpoints)
    if not paths and shipped_detector is None and detector is None:
        raise ValueError("checkpoints: expected at least one checkpoint file (or a detector), got none")
    networks, models, faces, pads, detector_state = {}, {}, {}, {}, None
    for path in paths:
        state = rel.read_weights_file(path)
        if rel.is_release(state):
            release = rel.release_from_state(state, path)
            if isinstance(release, rel.DetectorRelease):
                if detector is None and detector_state is None:
                    detector_state = (path, release.detector)
                continue
            obj_id, net, hierarchy = release.obj_id, release.network, release.hierarchy
            if obj_id in networks:
                raise ValueError(f"checkpoints: two checkpoints for object {obj_id} ({path})")
            model = _given_model(obj_id, objects, models_dir, path)
            if model is None:
                model = release.object
            elif model.content_hash() != release.mesh_hash:
                raise CheckpointError(
                    f"{path}: exported with another mesh of object {obj_id} than "
                    f"{model.source} (the network would not fit its model)"
                )
            own_detector = release.detector
            pads[obj_id] = roi_pad(release.config)
        else:
            state = check_checkpoint(state, path)
            config = _training_config(state["config"], path)
            obj_id = int(state["obj_id"])
            if obj_id in networks:
                raise ValueError(f"checkpoints: two checkpoints for object {obj_id} ({path})")
            model = _given_model(obj_id, objects, models_dir, path)
            if model is None:
                folder = Path(str(config.get("bop_root", "."))) / str(config.get("dataset", "")) / "models"
                model = _dataset_model(obj_id, folder, path)
            try:
                net, hierarchy = build_network(model, config)
            except (TypeError, ValueError) as e:
                raise CheckpointError(f"{path}: the training config gives no network ({e})") from None
            if state["fingerprint"] and hierarchy.key != state["fingerprint"]:
                raise CheckpointError(
                    f"{path}: trained on mesh hierarchy {state['fingerprint'][:12]}..., the "
                    f"model of object {obj_id} gives {hierarchy.key[:12]}... (another mesh or "
                    "settings)"
                )
            try:
                net.load_state_dict(state["model"])
            except RuntimeError as e:
                raise CheckpointError(
                    f"{path}: the weights do not fit the network ({str(e).splitlines()[0]})"
                ) from None
            own_detector = state.get("detector")
            pads[obj_id] = roi_pad(config)
        net = net.to(device).eval()
        if fuse:
            net.fuse_batchnorm()
        networks[obj_id], models[obj_id] = net, model
        faces[obj_id] = level0_faces(hierarchy)
        if detector is None and detector_state is None and isinstance(own_detector, dict):
            detector_state = (path, own_detector)
    if detector is None and detector_state is None and shipped_detector is not None:
        detector = shipped_detector
    if isinstance(detector, str) and rel.is_set_name(detector):
        _, shipped = rel.resolve_checkpoints(detector)
        if shipped is None:
            raise ValueError(f"detector: the shipped model set {detector!r} holds no detector")
        detector = shipped
    if isinstance(detector, (str, Path)):
        det = rel.read_weights_file(detector)
        if rel.is_release(det):
            release = rel.release_from_state(det, detector)
            if not isinstance(release, rel.DetectorRelease):
                raise CheckpointError(f"{detector}: a pose network's release file, not a detector")
            detector_state = (detector, release.detector)
        elif isinstance(det, dict) and isinstance(det.get("detector"), dict):
            detector_state = (detector, det["detector"])
        else:
            raise CheckpointError(f"{detector}: no 'detector' entry")
    if detector_state is not None:
        detector = _build_detector(*detector_state, device=device, fuse=fuse)
    return networks, models, detector, faces, pads


def _given_model(obj_id: int, objects, models_dir, path) -> ObjectModel | None:
    """The model of ``obj_id`` given by ``objects`` or ``models_dir`` (FileNotFoundError where that
    folder lacks it), or None when neither gives one."""
    if objects is not None and obj_id in objects:
        return objects[obj_id]
    if models_dir is not None:
        return _dataset_model(obj_id, Path(models_dir), path)
    return None


def _dataset_model(obj_id: int, folder: Path, path) -> ObjectModel:
    ply = folder / f"obj_{obj_id:06d}.ply"
    if not ply.is_file():
        raise FileNotFoundError(
            f"{path}: the model of object {obj_id} is not at {ply} (the training "
            "dataset's models folder); pass models_dir or objects"
        )
    return ObjectModel.from_bop(folder, obj_id)


def _training_config(d, path) -> Mapping:
    """A checkpoint's training config dict, checked for the fields the network is built from
    (CheckpointError naming the file otherwise)."""
    if not isinstance(d, Mapping):
        raise CheckpointError(f"{path}: unreadable training config (a {type(d).__name__}, not a mapping)")
    lacking = [k for k in NETWORK_FIELDS if not isinstance(d.get(k), int) or isinstance(d.get(k), bool)]
    if lacking:
        raise CheckpointError(f"{path}: the training config lacks integer {', '.join(lacking)}")
    return d


def level0_faces(hierarchy) -> np.ndarray:
    """(F, 3) int64 faces of a mesh hierarchy's finest level (the network's output mesh)."""
    f = hierarchy.faces[0]
    return f.cpu().numpy() if torch.is_tensor(f) else np.asarray(f)


def _build_detector(path, entry: Mapping, device: str, fuse: bool):
    det = rel.build_detector(entry, path).to(device).eval()
    return det.fuse_batchnorm() if fuse else det
