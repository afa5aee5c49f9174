"""Reading and writing datasets in the BOP format (https://bop.felk.cvut.cz).

Layout (``<root>/<dataset>/``)::

    camera.json                       default intrinsics (fx, fy, cx, cy, width, height, depth_scale)
    models*/models_info.json          per object: diameter, bbox, symmetries (see objects.py)
    models*/obj_{obj_id:06d}.ply      meshes, millimetres
    test_targets_bop19.json           [{scene_id, im_id, obj_id, inst_count}, ...]
    <split>/{scene_id:06d}/
        scene_gt.json                 {im_id: [{obj_id, cam_R_m2c (9, row-major), cam_t_m2c (3, mm)}, ...]}
        scene_camera.json             {im_id: {cam_K (9, row-major), depth_scale, ...}}
        scene_gt_info.json            {im_id: [{bbox_obj, bbox_visib, px_count_*, visib_fract}, ...]} (optional)
        rgb/{im_id:06d}.png|.jpg      colour images (or gray/ for grey-level datasets)
        depth/{im_id:06d}.png         uint16 depth, depth_mm = value * depth_scale (optional)
        mask/{im_id:06d}_{inst_id:06d}.png        full silhouette of GT instance inst_id (optional)
        mask_visib/{im_id:06d}_{inst_id:06d}.png  its visible part (optional)

Conventions: a pose maps model to camera, x_cam = R @ x_model + t, t in millimetres; K is the pinhole
matrix, u = fx * x / z + cx, v = fy * y / z + cy, with integer (u, v) at pixel centres (the pixel in row
i, column j is centred at (u, v) = (j, i)). A 2D box is [x, y, w, h] in pixels: (x, y) the column and row
of its top-left pixel, w = x_max - x_min and h = y_max - y_min over its pixels (BOP's ``calc_2d_bbox``),
[-1, -1, -1, -1] for an invisible object.

Every ``load_*`` has a paired ``save_*`` taking what the load returns, so that
``load_x(p)`` after ``save_x(p, content)`` gives back ``content``. Every save is atomic: the file is written
beside its destination under a temporary name and moved into place with ``os.replace``, so an interrupted
writer leaves either the old file or the new one, never a half-written one (durability against power loss,
which would need an fsync per file, is not attempted).

Errors: a missing required file raises FileNotFoundError naming it; a malformed one raises ValueError
naming the file and the element, e.g.
``ValueError(".../scene_gt.json: image 3, instance 0: 'cam_R_m2c' expected 9 numbers, got 8")``.
"""

from pymeshpose.data.bop._validate import orthonormalize
from pymeshpose.data.bop.dataset import BopDataset, BopImage, BopInstance, gt_info_from_masks
from pymeshpose.data.bop.files import (
    load_camera,
    load_json,
    load_models_info,
    load_scene_camera,
    load_scene_gt,
    load_scene_gt_info,
    load_targets,
    save_camera,
    save_json,
    save_models_info,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    save_targets,
)
from pymeshpose.data.bop.images import load_depth, load_image, load_mask, save_depth, save_image, save_mask
from pymeshpose.data.bop.results import load_bop_results, save_bop_results
from pymeshpose.data.bop.writer import BopWriter

__all__ = [
    "load_json",
    "save_json",
    "load_camera",
    "save_camera",
    "load_scene_gt",
    "save_scene_gt",
    "load_scene_camera",
    "save_scene_camera",
    "load_scene_gt_info",
    "save_scene_gt_info",
    "load_models_info",
    "save_models_info",
    "load_targets",
    "save_targets",
    "load_image",
    "save_image",
    "load_mask",
    "save_mask",
    "load_depth",
    "save_depth",
    "load_bop_results",
    "save_bop_results",
    "gt_info_from_masks",
    "orthonormalize",
    "BopInstance",
    "BopImage",
    "BopDataset",
    "BopWriter",
]
