"""A dependency-free RGB rasteriser for the arm, the desired circle and the traced path."""

from __future__ import annotations

import numpy as np

__all__ = ["draw_frame"]

_BG = np.array([255, 255, 255], dtype=np.uint8)


def _to_px(xy: np.ndarray, size: int, extent_m: float) -> np.ndarray:
    """World (m, y up, origin centred) -> pixel (col, row)."""
    s = (size - 1) / (2.0 * extent_m)
    return np.stack([(xy[..., 0] + extent_m) * s, (extent_m - xy[..., 1]) * s], axis=-1)


def _stamp(img: np.ndarray, pts: np.ndarray, color: tuple[int, int, int], radius: float) -> None:
    """Paint discs of ``radius`` px centred on ``pts (n, 2)`` (col, row)."""
    if pts.size == 0:
        return
    r = int(np.ceil(radius))
    offs = np.array([(dx, dy) for dx in range(-r, r + 1) for dy in range(-r, r + 1)
                     if dx * dx + dy * dy <= radius * radius + 0.25])
    c = np.rint(pts).astype(np.int64)
    allp = (c[:, None, :] + offs[None, :, :]).reshape(-1, 2)
    h, w = img.shape[:2]
    ok = (allp[:, 0] >= 0) & (allp[:, 0] < w) & (allp[:, 1] >= 0) & (allp[:, 1] < h)
    allp = allp[ok]
    img[allp[:, 1], allp[:, 0]] = color


def _polyline(img: np.ndarray, pts: np.ndarray, color: tuple[int, int, int], width: float) -> None:
    if len(pts) < 2:
        _stamp(img, pts, color, width / 2)
        return
    seg = np.diff(pts, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) * 2).astype(int))
    samples = [pts[i] + seg[i] * (np.arange(n[i])[:, None] / n[i]) for i in range(len(seg))]
    samples.append(pts[-1:])
    _stamp(img, np.concatenate(samples), color, width / 2)


def draw_frame(
    joints_xy: np.ndarray,
    desired_path_xy: np.ndarray,
    traced_path_xy: np.ndarray,
    size: int = 500,
    extent_m: float = 1.05,
) -> np.ndarray:
    """RGB image ``(size, size, 3)`` uint8 of the arm and paths, world square ``[-extent, extent]^2`` m.

    Args:
        joints_xy: base, elbow and tip positions, ``(3, 2)`` m.
        desired_path_xy: desired end-effector path, ``(n, 2)`` m (grey).
        traced_path_xy: end-effector path so far this trial, ``(m, 2)`` m (red).
    """
    img = np.empty((size, size, 3), dtype=np.uint8)
    img[:] = _BG
    _polyline(img, _to_px(np.array([[-extent_m, 0.0], [extent_m, 0.0]]), size, extent_m), (225, 225, 225), 1)
    _polyline(img, _to_px(desired_path_xy, size, extent_m), (150, 150, 150), 2)
    _polyline(img, _to_px(traced_path_xy, size, extent_m), (220, 40, 40), 2)
    j = _to_px(joints_xy, size, extent_m)
    _polyline(img, j[:2], (30, 60, 160), 10)
    _polyline(img, j[1:], (60, 120, 200), 8)
    _stamp(img, j[:2], (20, 20, 20), 6)
    _stamp(img, j[2:], (20, 20, 20), 4)
    return img
