import pytest
import torch

from pymeshpose.data.demo_object import make_demo_object
from pymeshpose.geometry.boxes import ROI_PAD
from pymeshpose.models.factory import NETWORK_FIELDS, build_hierarchy, build_network, has_rotation_head, roi_pad
from pymeshpose.train import TrainConfig


def test_a_config_and_its_dict_build_the_same_network():
    obj = make_demo_object(subdivisions=2)
    config = TrainConfig(roi_size=32, mesh_vertices=100)
    torch.manual_seed(3)
    a, ha = build_network(obj, config)
    torch.manual_seed(3)
    b, hb = build_network(obj, config.to_dict())
    assert ha.key == hb.key == build_hierarchy(obj, config).key
    assert a.roi_size == 32 and abs(hb.num_vertices[0] - 100) <= 5
    for (na, ta), (nb, tb) in zip(a.state_dict().items(), b.state_dict().items()):
        assert na == nb and torch.equal(ta, tb)


def test_roi_pad_and_missing_fields():
    assert roi_pad(TrainConfig(roi_pad=1.8)) == 1.8
    assert roi_pad({"roi_size": 64}) == ROI_PAD  # a config from before the pad was recorded
    with pytest.raises(KeyError):
        build_network(make_demo_object(subdivisions=1), {k: 1 for k in NETWORK_FIELDS if k != "mesh_levels"})
    with pytest.raises(ValueError, match="roi_pad"):
        TrainConfig(roi_pad=float("inf"))
    with pytest.raises(ValueError, match="roi_pad"):
        TrainConfig(roi_pad=0.0)


def test_rotation_head_follows_lambda_r():
    obj = make_demo_object(subdivisions=1)
    config = TrainConfig(roi_size=32, mesh_vertices=100, lambda_r=0.5)
    net, _ = build_network(obj, config)
    assert has_rotation_head(config) and net.graphcnn.rotation_head is not None
    assert has_rotation_head(config.to_dict())
    old = {k: v for k, v in config.to_dict().items() if k != "lambda_r"}  # a config from before the field
    assert not has_rotation_head(old) and build_network(obj, old)[0].graphcnn.rotation_head is None
    assert has_rotation_head(TrainConfig()) and not has_rotation_head(TrainConfig(lambda_r=0.0))
    with pytest.raises(ValueError, match="lambda_r"):
        TrainConfig(lambda_r=-1.0)
