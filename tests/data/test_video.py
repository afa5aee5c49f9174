import cv2
import numpy as np
import pytest

from pymeshpose.data.bop import save_image
from pymeshpose.data.video import open_frames


def _frames(n=5, h=24, w=32):
    return [np.full((h, w, 3), (10 * k, 255 - 10 * k, 3 * k), np.uint8) for k in range(n)]


def test_folder_frames_in_name_order(tmp_path):
    frames = _frames()
    for k in (3, 0, 4, 1, 2):  # written out of order
        save_image(tmp_path / f"{k:03d}.png", frames[k])
    (tmp_path / "notes.txt").write_text("not a frame")
    source = open_frames(tmp_path)
    assert (source.height, source.width, source.count, source.fps) == (24, 32, 5, None)
    read = list(source)
    assert len(read) == 5
    for a, b in zip(read, frames):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(RuntimeError, match="already read"):
        list(source)


def test_folder_frame_of_another_size_is_an_error(tmp_path):
    save_image(tmp_path / "0.png", _frames(1)[0])
    save_image(tmp_path / "1.png", np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="frame 1 is 10x10, the first is 32x24"):
        list(open_frames(tmp_path))


def test_video_frames(tmp_path):
    path = tmp_path / "v.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 12.0, (32, 24))
    for f in _frames(7):
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    source = open_frames(path)
    assert (source.height, source.width, source.fps, source.count) == (24, 32, 12.0, 7)
    read = list(source)
    assert len(read) == 7 and read[0].dtype == np.uint8 and read[0].shape == (24, 32, 3)
    # lossy codec: the colours come back close, in RGB order
    assert np.abs(read[2].astype(int) - _frames(7)[2].astype(int)).mean() < 12


@pytest.mark.parametrize("kind", ["missing", "damaged", "empty folder"])
def test_bad_sources(tmp_path, kind):
    if kind == "missing":
        with pytest.raises(FileNotFoundError, match="no such video file or folder"):
            open_frames(tmp_path / "nope.mp4")
        return
    if kind == "damaged":
        (tmp_path / "bad.avi").write_bytes(b"\x00" * 100)
        with pytest.raises(ValueError, match="bad.avi: OpenCV cannot open it|no frame could be decoded"):
            open_frames(tmp_path / "bad.avi")
        return
    with pytest.raises(ValueError, match="expected image files"):
        open_frames(tmp_path)
