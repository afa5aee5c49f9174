"""Frames of a video file or of a folder of images, read lazily as (H, W, 3) uint8 RGB.

:func:`open_frames` opens either: a video file that OpenCV's FFmpeg backend decodes (mp4, avi,
mkv, ...) or a folder whose image files (png, jpg, jpeg, bmp, tif, tiff) are the frames in the
order of their sorted names. The first frame is read at once, so that a missing, empty or
undecodable source fails with a clear error before any work starts; a frame that cannot be read
later ends a video (as its end does) and is an error in a folder.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

__all__ = ["FrameSource", "IMAGE_EXTS", "open_frames"]

#: File extensions (lower case) of the images a frame folder may hold.
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class FrameSource:
    """The frames of one video or folder (use :func:`open_frames`).

    Attributes:
        path: the video file or the folder.
        fps: the video's frame rate (None for a folder, or a video that does not state one).
        count: the number of frames (a folder's exact count; a video's from its header, None if unknown).
        height, width: the first frame's size; every frame has it.
    """

    def __init__(self, path: Path, first: np.ndarray, frames: Iterator[np.ndarray], fps, count):
        self.path = path
        self.fps = fps
        self.count = count
        self.height, self.width = first.shape[:2]
        self._first = first
        self._frames = frames
        self._used = False

    def __iter__(self) -> Iterator[np.ndarray]:
        if self._used:
            raise RuntimeError(f"{self.path}: the frames were already read; open the source again")
        self._used = True
        yield self._first
        for k, frame in enumerate(self._frames, start=1):
            if frame.shape[:2] != (self.height, self.width):
                raise ValueError(
                    f"{self.path}: frame {k} is {frame.shape[1]}x{frame.shape[0]}, the first is "
                    f"{self.width}x{self.height}"
                )
            yield frame


def open_frames(path) -> FrameSource:
    """Opens a video file or a folder of images (module docstring).

    Raises:
        FileNotFoundError: no such file or folder.
        ValueError: a folder without image files, a file OpenCV cannot decode, or a first frame that
            cannot be read.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS)
        if not files:
            raise ValueError(f"{path}: expected image files ({', '.join(IMAGE_EXTS)}) in the folder, found none")
        frames = (_read_image(p) for p in files)
        return FrameSource(path, next(frames), frames, None, len(files))
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such video file or folder of images")
    # FFmpeg's own diagnostics of a damaged file would precede the error below; OpenCV reads this
    # when its FFmpeg backend starts (the first capture of the process); a user's setting is kept
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        capture.release()
        raise ValueError(f"{path}: OpenCV cannot open it as a video (an unsupported or damaged file)")
    ok, frame = capture.read()
    if not ok or frame is None:
        capture.release()
        raise ValueError(f"{path}: no frame could be decoded (an empty or damaged video)")
    fps = capture.get(cv2.CAP_PROP_FPS)
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    return FrameSource(
        path, _rgb(frame), _video_frames(capture), fps if fps > 0 else None, count if count > 0 else None
    )


def _video_frames(capture) -> Iterator[np.ndarray]:
    try:
        while True:
            ok, frame = capture.read()
            if not ok or frame is None:
                return
            yield _rgb(frame)
    finally:
        capture.release()


def _read_image(path: Path) -> np.ndarray:
    from pymeshpose.data.bop import load_image

    return load_image(path)


def _rgb(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 2:
        return np.repeat(frame[:, :, None], 3, axis=2)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
