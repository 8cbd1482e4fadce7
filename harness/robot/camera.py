"""Camera frames on the runner's side: OpenCV capture (a device index or a video file) and the
one preprocessing step every frame takes before a network sees it.

Training renders RGB uint8 frames of exactly `image_size` pixels a side, so a frame from
anywhere (the robot over the wire, a USB camera, a recorded video) is converted to RGB and
resized to that square with OpenCV's area filter, and nothing else.
"""

from __future__ import annotations

import time

import numpy as np


def preprocess(frame: np.ndarray, size: int, bgr: bool = False) -> np.ndarray:
    """An [H, W, 3] uint8 frame -> RGB uint8 [size, size, 3]."""
    import cv2

    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"frame: need uint8 [H, W, 3], got {frame.dtype} {frame.shape}")
    if bgr:
        frame = frame[..., ::-1]
    if frame.shape[:2] != (size, size):
        frame = cv2.resize(np.ascontiguousarray(frame), (size, size),
                           interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(frame)


class VideoSource:
    """`cv2.VideoCapture` of a device index ("0") or a file path; `read()` -> (RGB frame,
    capture time ns), or None when no frame came (a stalled camera, a file's end:
    `loop=True` starts a file over)."""

    def __init__(self, src: str, loop: bool = False):
        import cv2

        self.src, self.loop = src, loop
        self._cap = cv2.VideoCapture(int(src) if str(src).isdigit() else str(src))
        if not self._cap.isOpened():
            raise ValueError(f"camera {src!r}: OpenCV cannot open it (a device index or a "
                             "video file)")

    def read(self):
        import cv2

        ok, frame = self._cap.read()
        if not ok and self.loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._cap.read()
        if not ok:
            return None
        return frame[..., ::-1].copy(), time.time_ns()  # OpenCV gives BGR

    def close(self):
        self._cap.release()


def parse_sources(pairs, cameras) -> dict:
    """['overhead=0', 'palm=clip.mp4'] -> {camera: VideoSource}; names must be the
    manifest's cameras."""
    out = {}
    for pair in pairs or []:
        name, sep, src = pair.partition("=")
        if not sep or name not in cameras:
            raise ValueError(f"--camera {pair!r}: expected NAME=SOURCE with NAME one of "
                             f"{', '.join(cameras)}")
        out[name] = VideoSource(src, loop=not src.isdigit())
    return out
