"""A small numpy rasteriser for ``render_mode="rgb_array"``, a matplotlib window for ``"human"``.

The rasteriser has no dependency; the window needs the ``plot`` extra.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.image import AxesImage

BG = np.array([250, 250, 250], np.uint8)
PATH = np.array([170, 170, 170], np.uint8)
SLOT = np.array([120, 120, 220], np.uint8)
COLORS = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75]],
    np.uint8,
)


class Canvas:
    """World-to-pixel mapping fitted to a bounding box, and drawing primitives."""

    def __init__(self, bounds: tuple[float, float, float, float], size: int = 400) -> None:
        x0, x1, y0, y1 = bounds
        span = max(x1 - x0, y1 - y0, 1e-6)
        self.size = size
        self.scale = (size - 20) / span
        self.cx, self.cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float)
        c = self.size / 2 + (xy[..., 0] - self.cx) * self.scale
        r = self.size / 2 - (xy[..., 1] - self.cy) * self.scale
        return np.stack([r, c], axis=-1)

    def blank(self) -> np.ndarray:
        return np.broadcast_to(BG, (self.size, self.size, 3)).copy()

    def polyline(self, img: np.ndarray, xy: np.ndarray, color, step_px: float = 0.7) -> None:
        px = self.to_px(xy)
        if len(px) < 2:
            return
        seg = np.diff(px, axis=0)
        n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step_px), 1).astype(int)
        pts = np.concatenate(
            [p + np.linspace(0, 1, k, endpoint=False)[:, None] * s for p, s, k in zip(px, seg, n)]
            + [px[-1:]]
        )
        self._plot(img, pts, color)

    def disk(self, img: np.ndarray, xy, radius_px: float, color, hollow: bool = False) -> None:
        r0, c0 = self.to_px(xy)
        R = int(np.ceil(radius_px)) + 1
        rr, cc = np.mgrid[-R : R + 1, -R : R + 1]
        d = np.hypot(rr + (np.round(r0) - r0), cc + (np.round(c0) - c0))
        mask = (d <= radius_px) & ((d >= radius_px - 1.5) if hollow else True)
        pts = np.stack([rr[mask] + np.round(r0), cc[mask] + np.round(c0)], -1)
        self._plot(img, pts, color)

    def _plot(self, img, pts, color) -> None:
        p = np.round(pts).astype(int)
        ok = (p[:, 0] >= 0) & (p[:, 0] < self.size) & (p[:, 1] >= 0) & (p[:, 1] < self.size)
        img[p[ok, 0], p[ok, 1]] = color


def draw_scene(
    canvas: Canvas,
    path_xy: np.ndarray,
    poses: np.ndarray,
    trails: list[np.ndarray],
    slots_xy: np.ndarray,
    robot_radius: float = 0.3,
) -> np.ndarray:
    """Reference path, trails, desired slots (hollow), robots (disk + heading line)."""
    img = canvas.blank()
    canvas.polyline(img, path_xy, PATH)
    for i, tr in enumerate(trails):
        col = (0.5 * COLORS[i % len(COLORS)] + 0.5 * BG).astype(np.uint8)
        canvas.polyline(img, tr, col)
    rpx = max(robot_radius * canvas.scale, 3.0)
    for s in slots_xy:
        canvas.disk(img, s, rpx, SLOT, hollow=True)
    for i, p in enumerate(poses):
        col = COLORS[i % len(COLORS)]
        canvas.disk(img, p[:2], rpx, col)
        tip = p[:2] + 2.0 * robot_radius * np.array([np.cos(p[2]), np.sin(p[2])])
        canvas.polyline(img, np.stack([p[:2], tip]), np.array([0, 0, 0], np.uint8))
    return img


class HumanWindow:
    """Shows frames in a matplotlib window (``render_mode="human"``)."""

    def __init__(self, fps: int) -> None:
        try:
            import matplotlib.pyplot as plt
        except ImportError as exc:
            from gymnasium.error import DependencyNotInstalled

            raise DependencyNotInstalled(
                "render_mode='human' needs matplotlib: pip install 'wmrf-env[plot]'"
            ) from exc
        self.plt = plt
        self.fig, self.ax = plt.subplots(figsize=(5, 5))
        self.ax.axis("off")
        self.im: AxesImage | None = None
        self.fps = fps

    def show(self, frame: np.ndarray) -> None:
        if self.im is None:
            self.im = self.ax.imshow(frame)
        else:
            self.im.set_data(frame)
        self.plt.pause(1.0 / self.fps)

    def close(self) -> None:
        self.plt.close(self.fig)
