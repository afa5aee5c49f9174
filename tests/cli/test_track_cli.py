import json

import cv2
import pytest

from pymeshpose.cli import track
from pymeshpose.data.bop import load_camera, save_camera, save_image
from pymeshpose.data.sequence import orbit_poses, render_sequence


@pytest.fixture(scope="module")
def clip(tiny_dataset, tmp_path_factory):
    """8 frames of the demo object (folder of PNGs and the same as an mp4), and its camera file."""
    from pymeshpose.data.objects import ObjectModel

    root = tmp_path_factory.mktemp("clip")
    camera = tiny_dataset / "demo" / "camera.json"
    cam = load_camera(camera)
    obj = ObjectModel.from_bop(tiny_dataset / "demo" / "models", 1)
    frames = render_sequence(
        obj,
        cam["K"],
        cam["width"],
        cam["height"],
        orbit_poses(8, cam["K"], cam["width"], cam["height"], distance=(400.0, 450.0)),
    )
    folder = root / "frames"
    for k, f in enumerate(frames):
        save_image(folder / f"{k:04d}.png", f)
    video = root / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (cam["width"], cam["height"]))
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    return folder, video, camera, len(frames)


def _args(ckpt, video, camera, out, *extra):
    return [
        "--checkpoint",
        str(ckpt),
        "--detector",
        "lmo",
        "--video",
        str(video),
        "--camera",
        str(camera),
        "--out",
        str(out),
        "--threads",
        "1",
        *extra,
    ]


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.parametrize("source", ["folder", "video"])
def test_writes_a_line_per_frame_an_overlay_and_a_summary(clip, tiny_checkpoint, tmp_path, capfd, source):
    folder, video, camera, n = clip
    out = tmp_path / "out"
    assert track.main(_args(tiny_checkpoint, folder if source == "folder" else video, camera, out)) == 0
    assert "tracked 8 frames" in capfd.readouterr().out
    lines = _lines(out / "poses.jsonl")
    assert [d["frame"] for d in lines] == list(range(n))
    assert lines[0]["detected"] is True
    for d in lines:
        assert set(d) == {"frame", "detected", "lost", "time_s", "poses"}
        for p in d["poses"]:
            assert p["source"] in ("track", "detector") and len(p["R"]) == 9 and len(p["t"]) == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == n and summary["detected_frames"] == sum(d["detected"] for d in lines)
    capture = cv2.VideoCapture(str(out / "overlay.mp4"))
    count = 0
    while capture.read()[0]:
        count += 1
    assert count == n


def test_max_frames_and_no_video(clip, tiny_checkpoint, tmp_path):
    folder, _, camera, _ = clip
    out = tmp_path / "out"
    assert track.main(_args(tiny_checkpoint, folder, camera, out, "--max-frames", "3", "--no-video")) == 0
    assert len(_lines(out / "poses.jsonl")) == 3 and not (out / "overlay.mp4").exists()


def test_an_interrupted_run_keeps_the_lines_written(clip, tiny_checkpoint, tmp_path, monkeypatch, capfd):
    import pymeshpose.data.video as video_module

    folder, _, camera, _ = clip
    real = video_module.open_frames

    class Interrupted:
        def __init__(self, source):
            self.source = source
            self.height, self.width, self.fps = source.height, source.width, None

        def __iter__(self):
            for k, frame in enumerate(self.source):
                if k == 3:
                    raise KeyboardInterrupt
                yield frame

    monkeypatch.setattr(video_module, "open_frames", lambda path: Interrupted(real(path)))
    out = tmp_path / "out"
    assert track.main(_args(tiny_checkpoint, folder, camera, out)) == 130
    assert "interrupted after 3 frames" in capfd.readouterr().err
    assert [d["frame"] for d in _lines(out / "poses.jsonl")] == [0, 1, 2]


def test_bad_sources_and_cameras_exit_2_with_one_line(clip, tiny_checkpoint, tmp_path, capfd):
    folder, _, camera, _ = clip
    garbage = tmp_path / "broken.mp4"
    garbage.write_bytes(b"not a video")
    empty = tmp_path / "empty"
    empty.mkdir()
    small = tmp_path / "small.json"
    cam = load_camera(camera)
    save_camera(small, {"K": cam["K"], "width": cam["width"] // 2, "height": cam["height"] // 2})
    far = tmp_path / "far.json"
    far.write_text(json.dumps({"cam_K": [300.0, 0, 5000.0, 0, 300.0, 120.0, 0, 0, 1]}))
    cases = [
        (_args(tiny_checkpoint, tmp_path / "nope.mp4", camera, tmp_path / "o"), "--video: .*nope.mp4: no such"),
        (_args(tiny_checkpoint, garbage, camera, tmp_path / "o"), "--video: .*cannot open it as a video"),
        (_args(tiny_checkpoint, empty, camera, tmp_path / "o"), "--video: .*expected image files"),
        (_args(tiny_checkpoint, folder, tmp_path / "nope.json", tmp_path / "o"), "--camera: .*no such file"),
        (
            _args(tiny_checkpoint, folder, small, tmp_path / "o"),
            "--camera: .*is for 160x120 images, the frames are 320x240",
        ),
        (_args(tiny_checkpoint, folder, far, tmp_path / "o"), "--camera: .*principal point"),
        (_args(tiny_checkpoint, folder, camera, tmp_path / "o", "--min-score", "-1"), "--min-score"),
        (_args(tiny_checkpoint, folder, camera, tmp_path / "o", "--min-mask", "1"), "--min-mask"),
        (
            _args(tiny_checkpoint, folder, camera, tmp_path / "o", "--detection-candidates", "0"),
            "--detection-candidates",
        ),
        (_args(tiny_checkpoint, folder, camera, tmp_path / "o", "--obj", "7"), "--obj"),
        (_args(tiny_checkpoint, folder, camera, tmp_path / "o", "--max-frames", "0"), "--max-frames"),
    ]
    import re

    for argv, match in cases:
        assert track.main(argv) == 2, match
        err = capfd.readouterr().err
        assert re.search(match, err), (match, err)
        # one line of ours (FFmpeg may have said why first, if a capture was opened before in this process)
        assert "Traceback" not in err and err.strip().splitlines()[-1].startswith("pymeshpose track: error: ")
        assert len([line for line in err.splitlines() if line.startswith("pymeshpose")]) == 1
    assert not (tmp_path / "o" / "poses.jsonl").exists()


def test_help_and_command_list(capfd):
    from pymeshpose.cli import main

    assert track.main(["--help"]) == 0
    assert "--video" in capfd.readouterr().out
    main.main(["--help"])
    assert "track" in capfd.readouterr().out
