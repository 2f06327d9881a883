"""Per-episode mp4 video with the instruction and the step outcome drawn on the frames."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

VIDEO_FPS = 10
VIDEO_EVERY = 2  # control steps per video frame (20 Hz control: 10 frames per second of simulation)


def _wrap_text(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return [*lines, line] if line else lines


class VideoRecorder:
    """Frames from the env's human render camera every `every` control steps, with text drawn on."""

    def __init__(self, base, path: Path, instruction: str, every: int = VIDEO_EVERY) -> None:
        self.base, self.path, self.instruction, self.every = base, path, instruction, every
        self.frames: list[np.ndarray] = []
        self.count = 0
        self.prediction = 0
        self.seconds = 0.0
        self.capture()

    def _frame(self) -> np.ndarray:
        img = self.base.render_rgb_array()
        if hasattr(img, "cpu"):
            img = img.cpu().numpy()
        img = np.asarray(img)
        return np.ascontiguousarray(img[0] if img.ndim == 4 else img).astype(np.uint8)

    def _annotate(self, img: np.ndarray, lines: list[tuple[str, tuple[int, int, int]]], top: bool) -> np.ndarray:
        import cv2

        h = img.shape[0]
        for i, (text, colour) in enumerate(lines):
            y = 18 + 16 * i if top else h - 10 - 16 * (len(lines) - 1 - i)
            cv2.putText(img, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(img, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
        return img

    def _compose(self, outcome: list[tuple[str, tuple[int, int, int]]] | None = None) -> np.ndarray:
        """The current frame with the instruction at the top and, at the bottom, the outcome lines
        (if any) above the prediction counter."""
        img = self._frame()
        width = max(20, img.shape[1] // 8)
        img = self._annotate(img, [(t, (255, 255, 255)) for t in _wrap_text(self.instruction, width)], top=True)
        bottom = [(t, colour) for text, colour in outcome or [] for t in _wrap_text(text, width)]
        return self._annotate(img, [*bottom, (f"prediction {self.prediction}", (255, 255, 0))], top=False)

    def capture(self) -> None:
        """Add the current frame (timed into `seconds`)."""
        t0 = time.perf_counter()
        self.frames.append(self._compose())
        self.seconds += time.perf_counter() - t0

    def on_step(self) -> None:
        """Count a control step; capture every `every`-th."""
        self.count += 1
        if self.count % self.every == 0:
            self.capture()

    def finish(self, success: bool, reason: str) -> str:
        """Write the mp4 (the last frame held for a second, with the outcome) and return its path."""
        import imageio.v2 as imageio

        t0 = time.perf_counter()
        text = "SUCCESS" if success else f"FAILED: {reason}"
        last = self._compose([(text, (0, 255, 0) if success else (255, 64, 64))])
        frames = [*self.frames, *([last] * VIDEO_FPS)]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.stem}.tmp{self.path.suffix}")
        imageio.mimwrite(tmp, frames, fps=VIDEO_FPS, macro_block_size=1)
        os.replace(tmp, self.path)
        self.seconds += time.perf_counter() - t0
        return str(self.path)
