"""Every annotated LM-O test instance rendered with its GT pose against BOP's scene_gt_info."""

import numpy as np
import pytest

from pymeshpose.data.bop import BopDataset
from pymeshpose.data.objects import ObjectModel
from pymeshpose.render import RenderObject, render_masks


@pytest.fixture(scope="module")
def rendered(shared_data):
    ds = BopDataset(shared_data, "lmo", "test")
    models, rows = {}, []
    for img in ds.images():
        objs = []
        for inst in img.instances:
            if inst.obj_id not in models:
                models[inst.obj_id] = ObjectModel.from_bop(shared_data / "lmo" / "models", inst.obj_id)
            m = models[inst.obj_id]
            objs.append(RenderObject(m.vertices, m.faces, inst.R, inst.t))
        # all objects of the scene together, so they occlude each other
        masks = render_masks(objs, img.K, img.image.shape[0], img.image.shape[1])
        for ours, inst in zip(masks.gt_info(), img.instances):
            rows.append((ours, inst))
    return rows


def test_every_instance_is_rendered(rendered):
    assert len(rendered) == 383


def test_rendered_bbox_obj_within_2px(rendered):
    worst = max(np.abs(np.subtract(ours["bbox_obj"], inst.bbox_obj)).max() for ours, inst in rendered)
    assert worst <= 2


def test_visible_fraction_consistent_with_visib_fract(rendered):
    # BOP measured visibility against the real depth image, where the benchvise (no GT in LM-O) and
    # the table also hide objects: they can only lower BOP's fraction below ours, never raise it.
    ours = np.array([o["visib_fract"] for o, _ in rendered])
    bop = np.array([inst.visib_fract for _, inst in rendered])
    assert (ours >= bop - 0.1).all()
    assert np.median(np.abs(ours - bop)) < 0.05
    assert np.corrcoef(ours, bop)[0, 1] > 0.8
