import math

import numpy as np
import pytest
import torch

import pymeshpose
from pymeshpose.train.task import split_by_image


def test_split_by_image_keeps_images_whole_and_is_seeded():
    keys = [(0, i // 3) for i in range(60)] + [(1, i) for i in range(10)]  # 20 images x 3 + 10 x 1
    held = split_by_image(keys, 0.2, seed=4)
    assert held.shape == (70,) and held.dtype == bool
    images = {k for k, h in zip(keys, held) if h}
    assert len(images) == 6  # round(0.2 * 30)
    assert all(h == (k in images) for k, h in zip(keys, held))
    np.testing.assert_array_equal(split_by_image(keys, 0.2, seed=4), held)
    assert not np.array_equal(split_by_image(keys, 0.2, seed=5), held)


def test_split_by_image_bounds():
    keys = [(0, i) for i in range(3)]
    assert split_by_image(keys, 0.0, 0).sum() == 0
    assert split_by_image(keys, 0.01, 0).sum() == 1  # some validation when asked for any
    assert split_by_image(keys, 0.99, 0).sum() == 2  # never every image
    assert split_by_image(keys[:1], 0.5, 0).sum() == 0
    assert split_by_image([], 0.5, 0).shape == (0,)


# -- the real task on a small synthetic LM-O set -------------------------------------------------

# The loss weights, schedule and augmentation these short runs were tuned with (the paper's lambda_p
# and lambda_m, a constant rate of 1e-3, no rotation head or teacher forcing, the basic
# augmentation): the defaults are the recipe for full-length runs (with the strong augmentation, a
# dozen epochs on six images need not lower the mask loss).
SMALL = dict(
    dataset="lmo",
    obj_id=1,
    roi_size=64,
    mesh_vertices=128,
    mesh_levels=2,
    val_fraction=0.5,
    batch_size=4,
    progress=False,
    lambda_p=5.0,
    lambda_m=1.0,
    lr=1e-3,
    lr_step=0,
    lambda_r=0.0,
    teacher_forcing=0.0,
    augment_recipe="basic",
)


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory, shared_data):
    from pymeshpose.data.synth import PoseRanges, synthesize

    root = tmp_path_factory.mktemp("synth")
    # the poses these tests' thresholds were measured on (a fixed training set, not a prior)
    poses = PoseRanges(distance=(600.0, 1200.0), elevation_deg=(0.0, 85.0), inplane_deg=(-60.0, 60.0))
    synthesize(shared_data, "lmo", [1], root, 12, seed=0, workers=1, poses=poses, progress=False)
    return root


@pytest.fixture(autouse=True)
def _hierarchy_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("PYMESHPOSE_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture
def one_thread():
    # The small network's ops are too small to gain from threads, and OpenMP threads that spin-wait
    # on a busy shared machine slow them down many times over; the kernels' own tests cover threading.
    before = pymeshpose.get_num_threads(), torch.get_num_threads()
    pymeshpose.set_num_threads(1)
    yield
    torch.set_num_threads(before[1])
    pymeshpose._core.set_num_threads(before[0])


@pytest.mark.slow
def test_build_task_then_a_few_dozen_steps_lower_every_loss(synth_root, tmp_path, one_thread):
    from pymeshpose.data.bop import BopDataset
    from pymeshpose.train import TrainConfig, fit
    from pymeshpose.train.task import LOSS_NAMES, build_task

    # with the auxiliary rotation head, so that its loss L_r is trained (and must fall) too
    config = TrainConfig(bop_root=str(synth_root), **{**SMALL, "epochs": 12, "val_every": 12, "lambda_r": 1.0})
    task = build_task(config)
    assert task.model.graphcnn.rotation_head is not None
    keys = BopDataset(synth_root, "lmo", "train_synth", obj_ids=[1]).image_keys
    train = {(int(task.train_set[i]["scene_id"]), int(task.train_set[i]["im_id"])) for i in range(len(task.train_set))}
    val = {(int(task.val_set[i]["scene_id"]), int(task.val_set[i]["im_id"])) for i in range(len(task.val_set))}
    assert not train & val and 4 <= len(val) <= 6 and train | val <= set(keys)
    assert task.model.canonical.shape[0] <= 140 and task.model.roi_size == 64
    assert task.obj_id == 1 and len(task.fingerprint) == 64
    again = build_task(config)
    for k, v in task.model.state_dict().items():
        assert torch.equal(v, again.model.state_dict()[k]), k

    result = fit(task, config, tmp_path / "run")
    first, last = result.history[0], result.history[-1]
    assert last["step"] == 12 * -(-len(task.train_set) // 4) >= 24
    for name in ("total", *LOSS_NAMES):
        assert last[f"train_{name}"] < first[f"train_{name}"], name
    for name in ("val_add_recall", "val_proj_recall", "val_rot_err_deg"):
        assert name in last and name not in first


@pytest.mark.slow
def test_overfitting_four_samples_gets_the_rotation_within_5_degrees(synth_root, tmp_path, one_thread):
    # Four fixed crops (no jitter, no augmentation), 100 steps of batch 4, the learning rate cut by
    # 0.3 every 10 epochs (at a constant 1e-3 the error oscillates between 3 and 10 degrees from
    # step 60 on); validated in eval mode
    # (BatchNorm running statistics) on the same four, through the full pose lifting.
    from torch.utils.data import Subset

    from pymeshpose.train import TrainConfig, fit
    from pymeshpose.train.task import LOSS_NAMES, build_task

    config = TrainConfig(
        bop_root=str(synth_root),
        **{**SMALL, "epochs": 25, "val_every": 25, "augment": False, "lr_step": 10, "lr_gamma": 0.3},
    )
    task = build_task(config)
    task.train_set = Subset(task.val_set, [0, 1, 2, 3] * 4)
    task.val_set = Subset(task.val_set, [0, 1, 2, 3])
    result = fit(task, config, tmp_path / "run")
    first, last = result.history[0], result.history[-1]
    assert last["step"] == 100
    assert first["train_L_r"] == last["train_L_r"] == 0.0  # no rotation head
    for name in ("total", *(n for n in LOSS_NAMES if n != "L_r")):
        assert last[f"train_{name}"] < first[f"train_{name}"], name
    assert last["val_rot_err_deg"] < 5.0


@pytest.mark.gpu
@pytest.mark.slow
def test_cuda_training_runs_the_pure_pytorch_paths(synth_root, tmp_path):
    from pymeshpose.train import TrainConfig, fit, load_checkpoint
    from pymeshpose.train.task import build_task

    config = TrainConfig(bop_root=str(synth_root), **{**SMALL, "epochs": 2, "device": "cuda"})
    result = fit(build_task(config), config, tmp_path / "run")
    assert next(result.model.parameters()).is_cuda
    last = result.history[-1]
    assert last["train_total"] < result.history[0]["train_total"]
    assert all(np.isfinite(v) for k, v in last.items() if k.startswith("val_"))
    assert load_checkpoint(tmp_path / "run" / "last.pt", obj_id=1)["epoch"] == 2


def _losses_and_gradients(task, batch, device: str):
    """The pose task's loss parts and the flattened parameter gradient of one batch, on ``device``."""
    import copy

    model = copy.deepcopy(task.model).to(device).eval()  # eval: BatchNorm's fixed statistics on both
    losses = copy.deepcopy(task.losses).to(device)
    parts = losses(model, {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()})
    parts["total"].backward()
    grad = torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None]).cpu()
    return {k: float(v.detach()) for k, v in parts.items()}, grad


def test_the_mask_target_is_the_visible_part_or_the_whole_silhouette(synth_root):
    from pymeshpose.train import TrainConfig
    from pymeshpose.train.task import build_task

    visib = build_task(TrainConfig(bop_root=str(synth_root), **SMALL))
    full = build_task(TrainConfig(bop_root=str(synth_root), **{**SMALL, "mask": "full"}))
    assert (visib.train_set.mask, visib.val_set.mask) == ("visib", "visib")
    assert (full.train_set.mask, full.val_set.mask) == ("full", "full")
    # the same crops (the same ROI, image and jitter); the full mask holds the visible one, and more
    # where an occluder (another object or a 2D shape) hides part of the ape
    grown = 0
    for i in range(len(visib.val_set)):
        a, b = visib.val_set[i], full.val_set[i]
        assert torch.equal(a["image"], b["image"])
        v, f = a["masks"][0] > 0.5, b["masks"][0] > 0.5
        assert not (v & ~f).any()
        grown += int((f & ~v).sum() > 0)
    assert grown >= 1
    with pytest.raises(ValueError, match="mask: expected 'visib' or 'full', got 'amodal'"):
        TrainConfig(mask="amodal")


def test_the_training_roi_jitter_is_the_configured_one(synth_root):
    from pymeshpose.train import TrainConfig
    from pymeshpose.train.task import build_task

    fixed = build_task(TrainConfig(bop_root=str(synth_root), **{**SMALL, "roi_shift": 0.0, "roi_scale": 0.0}))
    wide = build_task(TrainConfig(bop_root=str(synth_root), **{**SMALL, "roi_shift": 0.15, "roi_scale": 0.5}))
    assert (wide.train_set.shift, wide.train_set.scale) == (0.15, 0.5)
    shifts, sizes = [], []
    for epoch in range(6):
        fixed.train_set.set_epoch(epoch)
        wide.train_set.set_epoch(epoch)
        for i in range(len(fixed.train_set)):
            a, b = fixed.train_set[i]["roi"].double(), wide.train_set[i]["roi"].double()
            side = float(a[2] - a[0])
            shifts.append(float(((b[:2] + b[2:]) - (a[:2] + a[2:])).abs().max()) / 2 / side)
            sizes.append(abs(math.log2(float(b[2] - b[0]) / side)))
    # within the configured bounds, and beyond the default ones (0.1, 0.25) somewhere
    assert max(shifts) <= 0.15 + 1e-9 and max(sizes) <= 0.5 + 1e-9
    assert max(shifts) > 0.1 and max(sizes) > 0.25
    # held-out crops are never jittered
    for i in range(len(fixed.val_set)):
        assert torch.equal(fixed.val_set[i]["roi"], wide.val_set[i]["roi"])


def _one_batch(synth_root):
    from torch.utils.data import default_collate

    from pymeshpose.train import TrainConfig
    from pymeshpose.train.task import build_task

    task = build_task(TrainConfig(bop_root=str(synth_root), **SMALL))
    return task, (task.collate or default_collate)([task.val_set[i] for i in range(4)])


@pytest.mark.gpu
@pytest.mark.slow
def test_cuda_losses_and_gradients_match_the_cpu(synth_root):
    # The CUDA paths (pure PyTorch) compute what the CPU's C++ kernels compute, loss by loss and in
    # every parameter's gradient, on one batch of real training crops.
    task, batch = _one_batch(synth_root)
    cpu_parts, cpu_grad = _losses_and_gradients(task, batch, "cpu")
    cuda_parts, cuda_grad = _losses_and_gradients(task, batch, "cuda")
    for name, value in cpu_parts.items():
        assert cuda_parts[name] == pytest.approx(value, rel=1e-3, abs=1e-6), name
    assert cpu_grad.norm() > 0
    assert float((cuda_grad - cpu_grad).norm() / cpu_grad.norm()) < 1e-2


class _FixedParts(torch.nn.Module):
    """A stand-in criterion: L = L_s + L_g + lambda_p L_a with fixed parts."""

    weights = {"lambda_p": 5.0}

    def forward(self, outputs, targets):
        from pymeshpose.train.task import LOSS_NAMES

        parts = {name: torch.tensor(0.0) for name in LOSS_NAMES}
        parts.update(L_s=torch.tensor(1.0), L_g=torch.tensor(2.0), L_a=torch.tensor(0.5))
        return {"loss": parts["L_s"] + parts["L_g"] + 5.0 * parts["L_a"], **parts}


def test_pose_warmup_ramps_the_rotation_loss_weight_linearly():
    from pymeshpose.train.task import PoseLosses

    batch = {"image": torch.zeros(1), "masks": None, "heatmaps": None, "R_allo": None}

    def model(x):
        return {}

    losses = PoseLosses(_FixedParts(), pose_warmup=2.0)
    expected = {0.0: 3.0, 0.5: 3.0 + 0.25 * 2.5, 1.0: 3.0 + 0.5 * 2.5, 2.0: 5.5, 7.0: 5.5}
    for progress, total in expected.items():
        losses.set_progress(progress)
        out = losses(model, batch)
        assert float(out["total"]) == pytest.approx(total), progress
        assert float(out["L_a"]) == 0.5  # the logged part is the unweighted L_a
    assert float(PoseLosses(_FixedParts(), pose_warmup=2.0)(model, batch)["total"]) == 5.5  # outside fit: full
    assert float(PoseLosses(_FixedParts(), pose_warmup=0.0)(model, batch)["total"]) == 5.5
    with pytest.raises(ValueError, match="pose_warmup"):
        PoseLosses(_FixedParts(), pose_warmup=-1.0)


def test_teacher_forcing_hands_the_graphcnns_input_over_linearly():
    from pymeshpose.train import TrainConfig
    from pymeshpose.train.task import PoseLosses

    gt_mask, gt_heat = torch.ones(1, 1, 2, 2), torch.full((1, 1, 2, 2), 3.0)
    batch = {"image": torch.zeros(1), "masks": [gt_mask], "heatmaps": [gt_heat], "R_allo": None}
    calls = []

    def model(x, *given, teacher=None):
        calls.append((given, teacher))
        return {}

    losses = PoseLosses(_FixedParts(), teacher_forcing=4.0)
    for progress, share in {0.0: 1.0, 1.0: 0.75, 3.0: 0.25, 4.0: 0.0, 9.0: 0.0}.items():
        losses.set_progress(progress)
        assert losses.teacher_share == pytest.approx(share)
        calls.clear()
        losses(model, batch)
        ((given, teacher),) = calls
        if share > 0:
            assert given[0] is gt_mask and given[1] is gt_heat and teacher == pytest.approx(share)
        else:
            assert given == () and teacher is None  # the localizer's outputs alone
    assert PoseLosses(_FixedParts()).teacher_share == 0.0
    assert PoseLosses(_FixedParts(), teacher_forcing=4.0).teacher_share == 0.0  # outside fit
    with pytest.raises(ValueError, match="teacher_forcing"):
        PoseLosses(_FixedParts(), teacher_forcing=-1.0)
    assert TrainConfig().teacher_forcing == 10.0
    with pytest.raises(ValueError, match="teacher_forcing"):
        TrainConfig(teacher_forcing=-2.0)


def test_pose_warmup_is_a_config_field_and_a_train_flag():
    from pymeshpose.cli.train import _parser
    from pymeshpose.train import TrainConfig

    assert TrainConfig().pose_warmup == 2.0
    with pytest.raises(ValueError, match="pose_warmup"):
        TrainConfig(pose_warmup=-0.5)
    args = _parser().parse_args(
        [
            "--out",
            "x",
            "--pose-warmup",
            "0",
            "--lambda-m",
            "1000",
            "--lambda-p",
            "2",
            "--lr-step",
            "15",
            "--lr-gamma",
            "0.3",
            "--grad-clip",
            "2000",
            "--lambda-r",
            "0.5",
            "--teacher-forcing",
            "8",
        ]
    )
    assert args.teacher_forcing == 8.0
    assert (args.pose_warmup, args.lambda_m, args.lambda_p, args.lambda_r) == (0.0, 1000.0, 2.0, 0.5)
    assert (args.lr_step, args.lr_gamma, args.grad_clip) == (15, 0.3, 2000.0)
