"""RGB frames of the arm, its desired and traced paths, a zoomed tip inset and text (Pillow).

:class:`ArmRenderer` fixes the layout of a ``(W, H)`` frame once (the view fitted to the desired
path and the arm, the inset and error-plot panels placed where the arm never goes, the static
background drawn) and then makes each frame in a few ms: the moving parts are drawn at twice the
size and box-downsampled (2x2 supersampling, antialiased), the text is drawn at full size.
:func:`draw_frame` is the one-call pure form. :class:`SimView` renders one arm of a
:class:`~dolc_gym.sim.BatchSim` (used by both environments).

**Cost.** ``gymnasium.wrappers.RecordVideo`` on a ``render_mode="rgb_array"`` env takes a frame after
every agent step and plays them at the agent-step rate (real time, see :mod:`dolc_gym.registration`):
2001 frames for a 2 s trial at 1 kHz, so the frame's cost matters. A frame draws only what changes at
2x: the box around the traced path and the arm, the inset and the error plot are drawn on crops of
the 2x background, reduced and pasted on the background already reduced to the final size (the
crops lie on the 2x2 grid and whole-pixel offsets are exact, so the pixels are those of the frame
drawn whole, which is what happens when the arm reaches the error plot or leaves the frame); the
inset's grid is kept per half-width; and the glyph masks of the labels that repeat (scenario, inset
and plot labels) are kept and pasted, so only the changing line of the text bar is rasterised. At
768x432 on the 2-core reference machine (loaded): 7.0 -> 4.4 ms per frame (min of 5 x 200 frames,
process CPU time), the same pixels. For long recordings ``render_mode="rgb_array_list"`` is still
20x cheaper at 1 kHz: it draws a frame every ``render_every`` steps (50 per simulated second).

Frame content: a text bar (trial, time, ``|x - x_d|`` in mm, scenario, optional label); the
workspace view (grid every 0.1 m, base, grey desired path, red traced path, the arm, green ring at
the desired tip point, red dot at the actual tip); an inset centred on the desired point, half-width
5 mm (or the smallest of 10, 25, 50, 100, ... mm that holds the error), with the desired (green) and actual
(red) tip, the error vector, the local paths and a scale bar; and a plot of ``|x - x_d|`` over the trial.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

if TYPE_CHECKING:  # Pillow is imported when the first renderer is built
    from PIL import Image, ImageFont

__all__ = ["ArmRenderer", "Layout", "SimView", "draw_frame", "side_by_side", "render_timing", "DEFAULT_SIZE", "COLORS",
           "INSET_HALF_WIDTHS_MM", "TARGET_FPS"]

#: Default frame size (width, height) in pixels: 16:9, which leaves a column beside the workspace
#: (about 1.5:1) for the inset and the error plot; at 4:3 they go into its free corners.
DEFAULT_SIZE = (768, 432)
#: Inset half-widths (mm): the smallest holding the error (|e| <= 0.8 half-width) is used.
INSET_HALF_WIDTHS_MM = (5.0, 10.0, 25.0, 50.0, 100.0, 250.0, 500.0, 1000.0)

#: Drawing colours (RGB). ``desired`` and ``actual`` are the tip markers (also in the inset).
COLORS = {
    "background": (255, 255, 255),
    "bar": (243, 245, 249),
    "grid": (234, 236, 240),
    "axis": (205, 209, 216),
    "border": (150, 156, 166),
    "desired_path": (150, 150, 150),
    "traced_path": (235, 95, 70),
    "traced_path_inset": (240, 140, 120),
    "link1": (45, 75, 155),
    "link2": (75, 125, 205),
    "joint": (35, 35, 45),
    "desired": (0, 150, 70),
    "actual": (215, 30, 30),
    "error_vector": (60, 60, 70),
    "text": (25, 25, 35),
    "text_dim": (90, 95, 110),
    "plot": (215, 30, 30),
}

_SS = 2  # supersampling factor of the drawn (non-text) content


@lru_cache(maxsize=32)
def _font(px: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=max(6, int(px)))
    except (TypeError, ValueError, OSError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


@lru_cache(maxsize=512)
def _fit_font(text: str, px: float, width: float):
    """The font of size ``px`` or smaller (down to 60 %) for ``text`` to fit in ``width`` pixels."""
    f = _font(round(px))
    if hasattr(f, "getlength"):
        n = f.getlength(text)
        if n > width:
            f = _font(round(max(0.6 * px, px * width / n)))
    return f


def _text_mask(text: str, font: Any, xy: tuple[float, float], anchor: str | None) -> tuple[Image.Image, tuple[int, int]]:
    """The coverage mask ("L") of ``text`` drawn at ``xy`` and where to paste it: ``ImageDraw.text``'s
    own rasterisation (same glyph start fraction), so pasting ``fill`` through it gives the same pixels."""
    from PIL import Image, ImageDraw

    x, y = xy
    fx, fy = math.modf(x)[0], math.modf(y)[0]
    l, t, r, b = font.getbbox(text, anchor=anchor)
    ox, oy = 2 - math.floor(l), 2 - math.floor(t)  # margin for the fractional start and the bbox rounding
    mask = Image.new("L", (math.ceil(r) - math.floor(l) + 5, math.ceil(b) - math.floor(t) + 5), 0)
    ImageDraw.Draw(mask).text((ox + fx, oy + fy), text, fill=255, font=font, anchor=anchor)
    return mask, (int(x) - ox, int(y) - oy)


Box = tuple[int, int, int, int]  # x0, y0, x1, y1 (pixels, x1/y1 exclusive)


@dataclass(frozen=True)
class Layout:
    """Where everything is in a frame (pixels of the final frame; y down).

    ``px = view_origin_px[0] + (x - world_origin_m[0]) * scale_px_per_m`` and
    ``py = view_origin_px[1] + (world_origin_m[1] - y) * scale_px_per_m`` map world metres
    (``world_origin_m`` is the world point at ``view_origin_px``: top-left of the view box).
    """

    size: tuple[int, int]
    text_box: Box
    view_box: Box
    scale_px_per_m: float
    world_origin_m: tuple[float, float]
    view_origin_px: tuple[float, float]
    inset_box: Box
    plot_box: Box | None

    def to_px(self, xy: np.ndarray, factor: float = 1.0) -> np.ndarray:
        """World (m) -> pixel (col, row) of the final frame (times ``factor``)."""
        xy = np.asarray(xy, dtype=np.float64)
        s = self.scale_px_per_m
        col = self.view_origin_px[0] + (xy[..., 0] - self.world_origin_m[0]) * s
        row = self.view_origin_px[1] + (self.world_origin_m[1] - xy[..., 1]) * s
        return np.stack([col, row], axis=-1) * factor

    @property
    def inset_side_px(self) -> int:
        return self.inset_box[2] - self.inset_box[0]

    def inset_px_per_mm(self, half_width_mm: float) -> float:
        """Inset scale (px per mm) at a given half-width."""
        return self.inset_side_px / (2.0 * half_width_mm)


def _corner_room(pts: np.ndarray, box: Box, aspect: float) -> list[tuple[float, str]]:
    """For each corner of ``box``: the largest height ``h`` of a ``(aspect h) x h`` rectangle in that
    corner containing none of ``pts`` (pixels); a point blocks it iff it lies inside."""
    x0, y0, x1, y1 = box
    out = []
    for name, cx, cy, sx, sy in (("br", x1, y1, -1, -1), ("bl", x0, y1, 1, -1), ("tr", x1, y0, -1, 1),
                                 ("tl", x0, y0, 1, 1)):
        dx = (pts[:, 0] - cx) * sx
        dy = (pts[:, 1] - cy) * sy
        inside = (dx > 0) & (dy > 0)
        limit = min(x1 - x0, y1 - y0) * 1.0
        if inside.any():
            limit = min(limit, float(np.min(np.maximum(dx[inside] / aspect, dy[inside]))))
        out.append((limit, name))
    return out


def _corner_box(box: Box, corner: str, w: int, h: int) -> Box:
    x0, y0, x1, y1 = box
    left = corner[1] == "l"
    top = corner[0] == "t"
    bx0 = x0 if left else x1 - w
    by0 = y0 if top else y1 - h
    return (int(bx0), int(by0), int(bx0 + w), int(by0 + h))


def _segment_points(joints: np.ndarray, n: int = 24) -> np.ndarray:
    """Points along the links of arm poses ``joints (m, 3, 2)``."""
    u = np.linspace(0.0, 1.0, n)[None, :, None]
    a = joints[:, 0:1] + (joints[:, 1:2] - joints[:, 0:1]) * u
    b = joints[:, 1:2] + (joints[:, 2:3] - joints[:, 1:2]) * u
    return np.concatenate([a, b], axis=1).reshape(-1, 2)


def make_layout(fit_xy: np.ndarray, size: tuple[int, int] = DEFAULT_SIZE, margin_m: float = 0.035) -> Layout:
    """Fit the world points ``fit_xy (n, 2)`` (m) tightly into a frame of ``size`` and place the panels.

    Wide frames get a right column (inset above the error plot); otherwise the inset and the plot
    go into the frame's two largest corners free of ``fit_xy`` (the desired path and the arm's links).
    """
    W, H = (int(v) for v in size)
    if W < 64 or H < 48:
        raise ValueError(f"frame size must be at least 64x48 pixels, got {W}x{H}")
    pts = np.asarray(fit_xy, dtype=np.float64).reshape(-1, 2)
    lo = pts.min(axis=0) - margin_m
    hi = pts.max(axis=0) + margin_m
    ww, wh = hi - lo
    tb = int(np.clip(round(0.1 * H), 22, 64))
    pad = max(3, round(0.012 * min(W, H)))
    mx0, my0, mx1, my1 = 0, tb, W, H
    mw, mh = mx1 - mx0, my1 - my0
    s = min((mw - 2 * pad) / ww, (mh - 2 * pad) / wh)
    free_w = mw - 2 * pad - s * ww
    free_h = mh - 2 * pad - s * wh
    column = free_w >= 0.3 * mh
    row = not column and free_h >= 0.3 * mw
    if column:  # world on the left, panels on the right
        vx0, vy0 = mx0 + pad, my0 + pad + 0.5 * free_h
    elif row:  # world on top, panels below
        vx0, vy0 = mx0 + pad + 0.5 * free_w, my0 + pad
    else:
        vx0, vy0 = mx0 + pad + 0.5 * free_w, my0 + pad + 0.5 * free_h
    base: dict[str, Any] = dict(size=(W, H), text_box=(0, 0, W, tb), view_box=(mx0, my0, mx1, my1),
                                scale_px_per_m=float(s), world_origin_m=(float(lo[0]), float(hi[1])),
                                view_origin_px=(float(vx0), float(vy0)))
    plot_box: Box | None = None
    if column:
        cx0, cx1 = int(math.ceil(vx0 + s * ww + pad)), W - pad
        cy0, cy1 = my0 + pad, H - pad
        cw, ch = cx1 - cx0, cy1 - cy0
        side = int(min(cw, 0.7 * ch))
        inset = (cx0 + (cw - side) // 2, cy0, cx0 + (cw - side) // 2 + side, cy0 + side)
        if ch - side - pad >= 36:
            plot_box = (cx0, cy0 + side + pad, cx1, cy1)
    elif row:
        ry0, ry1 = int(math.ceil(vy0 + s * wh + pad)), H - pad
        rx0, rx1 = mx0 + pad, W - pad
        rh = ry1 - ry0
        side = int(min(rh, 0.5 * (rx1 - rx0)))
        inset = (rx0, ry0, rx0 + side, ry0 + side)
        if rx1 - rx0 - side - pad >= 60:
            plot_box = (rx0 + side + pad, ry0, rx1, ry1)
    else:
        lay = Layout(**base, inset_box=(0, 0, 1, 1), plot_box=None)
        # keep clear of the links (half their width) and of the path, plus a few pixels
        keep = 0.5 * 10 + 2
        px = lay.to_px(pts)
        area = (mx0 + pad, my0 + pad, mx1 - pad, my1 - pad)
        rooms = sorted(_corner_room(px, area, 1.0), reverse=True)
        side = int(max(40, min(rooms[0][0] - keep, 0.45 * min(mw, mh))))
        inset = _corner_box(area, rooms[0][1], side, side)
        aspect = 1.7
        prow = sorted(r for r in _corner_room(px, area, aspect) if r[1] != rooms[0][1])[::-1]
        ph = int(min(prow[0][0] - keep, 0.35 * mh))
        if ph >= 40:
            plot_box = _corner_box(area, prow[0][1], int(aspect * ph), ph)
    ix0, iy0, ix1, iy1 = (int(v) for v in inset)
    return Layout(**base, inset_box=(ix0, iy0, ix1, iy1), plot_box=plot_box)


def _nice_ceiling(v: float) -> float:
    """Smallest of 1, 2, 5 x 10^k at or above ``v`` (v > 0)."""
    e = math.floor(math.log10(v))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10.0 ** e >= v * (1 - 1e-9):
            return m * 10.0 ** e
    return 10.0 ** (e + 1)


def _fmt_mm(v: float) -> str:
    return f"{v:.3f}" if v < 10 else (f"{v:.2f}" if v < 100 else f"{v:.1f}")


def _pts(a: np.ndarray) -> list[tuple[float, float]]:
    return [tuple(p) for p in a.tolist()]


def _decimate(a: np.ndarray, max_points: int) -> np.ndarray:
    n = len(a)
    if n <= max_points:
        return a
    step = int(math.ceil(n / max_points))
    idx = np.arange(0, n, step)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    return a[idx]


class ArmRenderer:
    """Frames of one task's arm: layout and static background computed once.

    Args:
        desired_path_xy: the desired end-effector path ``(n, 2)`` m (drawn grey, fitted in view).
        size: frame ``(width, height)`` px, default :data:`DEFAULT_SIZE`.
        fit_xy: extra world points the view must hold (m), e.g. the links along the reference
            (:func:`reference_arm_points`); the base (origin) is always included.
        period_s: trial period (s), the error plot's time axis (default: no time axis known: 2 s).
        inset_half_mm: fixed inset half-width (mm); ``None`` (default) picks from
            :data:`INSET_HALF_WIDTHS_MM` the smallest with ``|e| <= 0.8`` half-width.
    """

    def __init__(self, desired_path_xy: np.ndarray, size: Sequence[int] = DEFAULT_SIZE, fit_xy: np.ndarray | None = None,
                 period_s: float = 2.0, inset_half_mm: float | None = None) -> None:
        size = tuple(int(v) for v in size)
        if len(size) != 2:
            raise ValueError(f"size must be (width, height) in pixels, got {size!r}")
        path = np.asarray(desired_path_xy, dtype=np.float64).reshape(-1, 2)
        fit = [path, np.zeros((1, 2))]
        if fit_xy is not None:
            fit.append(np.asarray(fit_xy, dtype=np.float64).reshape(-1, 2))
        self.layout = lay = make_layout(np.concatenate(fit), size)
        self.size = size
        self.desired_path_xy = path
        self.period_s = float(period_s)
        if inset_half_mm is not None and not (np.isfinite(inset_half_mm) and inset_half_mm > 0):
            raise ValueError(f"inset_half_mm must be positive, got {inset_half_mm!r}")
        self.inset_half_mm = inset_half_mm
        W, H = size
        s = lay.scale_px_per_m
        # line widths and marker radii (final px) scale gently with the view
        k = float(np.clip(s / 560.0, 0.45, 2.0))
        self._w = {"link1": max(3.0, 10 * k), "link2": max(2.5, 8 * k), "path": max(1.5, 2 * k),
                   "joint": max(2.5, 6.5 * k), "tip": max(2.0, 3.5 * k), "ring": max(4.0, 8 * k)}
        self._plot_ymax = 1.0
        self._bg = self._background()
        self._bg1 = self._bg.reduce(_SS)  # the background at the final size: the frame's unchanging part
        self._text_cache: dict[tuple, tuple[Image.Image, tuple[int, int]]] = {}  # see _text
        self._inset_grids: dict[tuple[int, float], Image.Image] = {}  # see _inset_image

    # -------------------------------------------------------------- static
    def _background(self) -> Image.Image:
        from PIL import Image, ImageDraw

        lay, F, C = self.layout, _SS, COLORS
        W, H = self.size
        img = Image.new("RGB", (W * F, H * F), C["background"])
        d = ImageDraw.Draw(img)
        vx0, vy0, vx1, vy1 = lay.view_box
        # grid every 0.1 m over the whole view (world lines through the base are darker)
        s = lay.scale_px_per_m
        wx_lo = lay.world_origin_m[0] - (lay.view_origin_px[0] - vx0) / s
        wx_hi = lay.world_origin_m[0] + (vx1 - lay.view_origin_px[0]) / s
        wy_hi = lay.world_origin_m[1] + (lay.view_origin_px[1] - vy0) / s
        wy_lo = lay.world_origin_m[1] - (vy1 - lay.view_origin_px[1]) / s
        for gx in np.arange(math.ceil(wx_lo * 10), math.floor(wx_hi * 10) + 1) / 10:
            c = lay.to_px(np.array([gx, 0.0]), F)[0]
            d.line([(c, vy0 * F), (c, vy1 * F)], fill=C["axis"] if abs(gx) < 1e-9 else C["grid"], width=F)
        for gy in np.arange(math.ceil(wy_lo * 10), math.floor(wy_hi * 10) + 1) / 10:
            r = lay.to_px(np.array([0.0, gy]), F)[1]
            d.line([(vx0 * F, r), (vx1 * F, r)], fill=C["axis"] if abs(gy) < 1e-9 else C["grid"], width=F)
        # base mount
        o = lay.to_px(np.zeros(2), F)
        b = self._w["joint"] * 1.8 * F
        d.polygon([(o[0], o[1]), (o[0] - b, o[1] + 1.4 * b), (o[0] + b, o[1] + 1.4 * b)], fill=C["border"])
        # desired path
        d.line(_pts(lay.to_px(_decimate(self.desired_path_xy, 800), F)), fill=C["desired_path"],
               width=max(1, round(self._w["path"] * F)), joint="curve")
        # panels and text bar
        x0, y0, x1, y1 = lay.text_box
        d.rectangle([x0 * F, y0 * F, x1 * F - 1, y1 * F - 1], fill=C["bar"])
        d.line([(0, y1 * F - 1), (W * F, y1 * F - 1)], fill=C["axis"], width=F)
        for box in (lay.inset_box, lay.plot_box):
            if box is not None:
                d.rectangle([box[0] * F, box[1] * F, box[2] * F - 1, box[3] * F - 1], fill=C["background"],
                            outline=C["border"], width=F)
        return img

    # --------------------------------------------------------------- frame
    def inset_half_width_mm(self, error_mm: float) -> float:
        """The inset half-width (mm) used for a tracking error of ``error_mm``."""
        if self.inset_half_mm is not None:
            return float(self.inset_half_mm)
        for hw in INSET_HALF_WIDTHS_MM:
            if error_mm <= 0.8 * hw:
                return hw
        return INSET_HALF_WIDTHS_MM[-1]

    def frame(self, joints_xy: np.ndarray, traced_path_xy: np.ndarray | None = None, desired_xy: np.ndarray | None = None,
              *, trial: int | None = None, time_s: float | None = None, scenario: str | None = None,
              label: str | None = None, error_trace: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """One frame, ``(H, W, 3)`` uint8.

        Args:
            joints_xy: base, elbow and tip positions ``(3, 2)`` m.
            traced_path_xy: the tip's path so far ``(m, 2)`` m (red), or ``None``.
            desired_xy: the desired tip point now ``(2,)`` m (green ring, inset centre); default the
                tip (zero error).
            trial: trial number shown (as given; the envs show 1 for the first trial).
            time_s: time into the trial (s).
            scenario: scenario name shown.
            label: extra text (e.g. the controller).
            error_trace: ``(times_s, errors_m)`` of ``|x - x_d|`` so far, for the error plot.
        """
        from PIL import ImageDraw

        lay, F = self.layout, _SS
        joints = np.asarray(joints_xy, dtype=np.float64).reshape(3, 2)
        tip = joints[2]
        xd = tip if desired_xy is None else np.asarray(desired_xy, dtype=np.float64).reshape(2)
        err = tip - xd
        err_mm = 1e3 * float(math.hypot(err[0], err[1]))
        tr_px = None
        if traced_path_xy is not None and len(traced_path_xy) > 1:
            tr_px = lay.to_px(_decimate(np.asarray(traced_path_xy, dtype=np.float64).reshape(-1, 2), 600), F)
        j = lay.to_px(joints, F)
        pd_ = lay.to_px(xd, F)
        hw = self.inset_half_width_mm(err_mm)
        sub = self._inset_image(xd, tip, hw, traced_path_xy)
        x0, y0 = lay.inset_box[:2]
        box = self._moving_box(tr_px, j, pd_)
        if box is None:  # the whole frame at 2x (the arm near a panel or out of the frame)
            img = self._bg.copy()
            self._draw_arm(ImageDraw.Draw(img), tr_px, j, pd_)
            img.paste(sub, ((x0 + 1) * F, (y0 + 1) * F))
            if lay.plot_box is not None and error_trace is not None:
                self._draw_plot(img, lay.plot_box, error_trace)
            out = img.reduce(F)
        else:  # only the boxes that change at 2x, on the reduced background: the same pixels
            out = self._bg1.copy()
            img = self._bg.crop(box)
            self._draw_arm(ImageDraw.Draw(img), tr_px, j, pd_, box[:2])
            out.paste(img.reduce(F), (box[0] // F, box[1] // F))
            out.paste(sub.reduce(F), (x0 + 1, y0 + 1))
            if lay.plot_box is not None and error_trace is not None:
                pb = lay.plot_box
                img = self._bg.crop((pb[0] * F, pb[1] * F, pb[2] * F, pb[3] * F))
                self._draw_plot(img, pb, error_trace, (pb[0] * F, pb[1] * F))
                out.paste(img.reduce(F), pb[:2])
        self._draw_text(out, trial, time_s, err_mm, scenario, label, hw, error_trace)
        return np.array(out)

    def _moving_box(self, tr_px: np.ndarray | None, j: np.ndarray, pd_: np.ndarray) -> Box | None:
        """The box (2x pixels, on the 2x2 grid) holding the traced path and the arm, or ``None`` when it
        leaves the frame or meets the error plot (drawn over them) and the frame is drawn whole."""
        F, W, H = _SS, self.size[0] * _SS, self.size[1] * _SS
        pts = [j, pd_.reshape(1, 2)] + ([tr_px] if tr_px is not None else [])
        allp = np.concatenate(pts)
        pad = max(self._w.values()) * F + 2 * F  # the widest line or marker, plus its rounding
        lo, hi = allp.min(axis=0) - pad, allp.max(axis=0) + pad
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            return None
        bx0, by0 = int(lo[0] // F) * F, int(lo[1] // F) * F
        bx1, by1 = int(-(-hi[0] // F)) * F, int(-(-hi[1] // F)) * F
        if bx0 < 0 or by0 < 0 or bx1 > W or by1 > H:
            return None
        pb = self.layout.plot_box
        if pb is not None and bx0 < pb[2] * F and pb[0] * F < bx1 and by0 < pb[3] * F and pb[1] * F < by1:
            return None
        return (bx0, by0, bx1, by1)

    def _draw_arm(self, d: Any, tr_px: np.ndarray | None, j: np.ndarray, pd_: np.ndarray,
                  origin: tuple[int, int] = (0, 0)) -> None:
        """The traced path, the desired-point ring and the arm (2x pixels, less ``origin``: a box of the
        frame; the subtraction of whole pixels is exact, so the box holds the frame's own pixels)."""
        F, C, w = _SS, COLORS, self._w
        o = np.asarray(origin, dtype=np.float64)
        if tr_px is not None:
            d.line(_pts(tr_px - o), fill=C["traced_path"], width=max(1, round(w["path"] * F)))
        j, pd_ = j - o, pd_ - o
        r = w["ring"] * F
        d.ellipse([pd_[0] - r, pd_[1] - r, pd_[0] + r, pd_[1] + r], outline=C["desired"], width=max(2, round(0.3 * r)))
        d.line([tuple(j[0]), tuple(j[1])], fill=C["link1"], width=round(w["link1"] * F))
        d.line([tuple(j[1]), tuple(j[2])], fill=C["link2"], width=round(w["link2"] * F))
        for p, rad, col in ((j[0], w["joint"], C["joint"]), (j[1], w["joint"], C["joint"]),
                            (j[2], w["link2"] * 0.5, C["link2"]), (j[2], w["tip"], C["actual"])):
            rr = rad * F
            d.ellipse([p[0] - rr, p[1] - rr, p[0] + rr, p[1] + rr], fill=col)

    def _inset_image(self, xd: np.ndarray, tip: np.ndarray, hw: float, traced: np.ndarray | None) -> Image.Image:
        """The inset's inside (2x pixels), pasted at the inset box's corner within its 1-px border."""
        from PIL import Image, ImageDraw

        lay, F, C = self.layout, _SS, COLORS
        x0, y0, x1, y1 = lay.inset_box
        n = (x1 - x0 - 2) * F  # inside the 1-px border
        ppm = n / (2.0 * hw * 1e-3)  # px per m (supersampled)
        g = hw / 5.0  # grid: 5 cells per half-width
        grid = self._inset_grids.get((n, hw))
        if grid is None:  # the grid is centred on the desired point: the same for every frame at this hw
            grid = Image.new("RGB", (n, n), C["background"])
            dg = ImageDraw.Draw(grid)
            for i in range(-5, 6):
                c = n / 2 + i * g * 1e-3 * ppm
                col = C["axis"] if i == 0 else C["grid"]
                dg.line([(c, 0), (c, n)], fill=col, width=F)
                dg.line([(0, c), (n, c)], fill=col, width=F)
            self._inset_grids[(n, hw)] = grid
        sub = grid.copy()
        d = ImageDraw.Draw(sub)

        def to(p: np.ndarray) -> np.ndarray:
            p = np.asarray(p, dtype=np.float64)
            return np.stack([n / 2 + (p[..., 0] - xd[0]) * ppm, n / 2 - (p[..., 1] - xd[1]) * ppm], axis=-1)

        reach = 1.5 * hw * 1e-3

        def near(path: np.ndarray, centre: np.ndarray) -> np.ndarray:
            m = np.max(np.abs(path - centre), axis=1) <= reach
            if not m.any():
                return path[:0]
            idx = np.flatnonzero(m)
            return path[max(0, idx[0] - 1):idx[-1] + 2]

        lw = max(1, round(1.5 * F))
        dp = near(self.desired_path_xy, xd)
        if len(dp) > 1:
            d.line(_pts(to(dp)), fill=C["desired_path"], width=lw)
        if traced is not None and len(traced) > 1:
            tp = near(np.asarray(traced, dtype=np.float64).reshape(-1, 2)[-600:], tip)
            if len(tp) > 1:
                d.line(_pts(to(tp)), fill=C["traced_path_inset"], width=lw)
        a, b = to(xd), to(tip)
        mr = max(3.0, 0.045 * n)  # marker radius (supersampled px)
        L = float(np.hypot(*(b - a)))
        if L > mr:  # error vector with an arrow head at the actual tip
            u = (b - a) / L
            tipp = b - u * mr
            d.line([tuple(a), tuple(tipp)], fill=C["error_vector"], width=max(1, round(1.2 * F)))
            hl = min(1.6 * mr, 0.5 * L)
            v = np.array([-u[1], u[0]])
            d.polygon([tuple(tipp), tuple(tipp - u * hl + v * 0.45 * hl), tuple(tipp - u * hl - v * 0.45 * hl)],
                      fill=C["error_vector"])
        d.ellipse([b[0] - mr, b[1] - mr, b[0] + mr, b[1] + mr], fill=C["actual"])
        rr = 1.6 * mr
        d.ellipse([a[0] - rr, a[1] - rr, a[0] + rr, a[1] + rr], outline=C["desired"], width=max(2, round(0.35 * mr)))
        d.line([(a[0] - rr, a[1]), (a[0] + rr, a[1])], fill=C["desired"], width=max(1, round(0.25 * mr)))
        d.line([(a[0], a[1] - rr), (a[0], a[1] + rr)], fill=C["desired"], width=max(1, round(0.25 * mr)))
        # scale bar: one grid cell
        bar = g * 1e-3 * ppm
        by = n - 0.07 * n
        d.line([(0.06 * n, by), (0.06 * n + bar, by)], fill=C["text"], width=max(2, round(1.5 * F)))
        return sub

    def _draw_plot(self, img: Image.Image, plot_box: Box, error_trace: tuple[np.ndarray, np.ndarray],
                   origin: tuple[int, int] = (0, 0)) -> None:
        """The error plot on ``img`` (2x pixels, less ``origin``: the frame or the plot box's crop)."""
        from PIL import ImageDraw

        F, C = _SS, COLORS
        x0, y0, x1, y1 = plot_box
        t = np.asarray(error_trace[0], dtype=np.float64).ravel()
        e = 1e3 * np.asarray(error_trace[1], dtype=np.float64).ravel()
        if len(t) < 2:
            return
        ymax = _nice_ceiling(max(float(np.max(e)), 1e-3))
        px0, px1 = (x0 + 4) * F, (x1 - 4) * F
        py0, py1 = (y0 + 0.3 * (y1 - y0)) * F, (y1 - 4) * F  # the top 30 % holds the labels
        pts = _decimate(np.stack([px0 + (px1 - px0) * np.clip(t / self.period_s, 0, 1),
                                  py1 - (py1 - py0) * np.clip(e / ymax, 0, 1)], axis=1), 400)
        ox, oy = origin
        d = ImageDraw.Draw(img)
        d.line([(px0 - ox, py1 - oy), (px1 - ox, py1 - oy)], fill=C["axis"], width=F)
        d.line([(px0 - ox, py0 - oy), (px1 - ox, py0 - oy)], fill=C["grid"], width=F)
        d.line(_pts(pts - np.array(origin, dtype=np.float64)), fill=C["plot"], width=max(1, round(1.5 * F)))
        self._plot_ymax = ymax

    def _text(self, out: Image.Image, xy: tuple[float, float], text: str, font: Any, fill: tuple[int, int, int],
              anchor: str | None = None) -> None:
        """``ImageDraw.Draw(out).text(xy, text, fill, font, anchor)``, with the glyph mask of a text seen
        before reused (the labels repeat every frame; rasterising them was half the frame's cost)."""
        if not text:
            return
        if not hasattr(font, "getbbox") or not hasattr(font, "size"):  # the fixed bitmap font: draw directly
            from PIL import ImageDraw

            ImageDraw.Draw(out).text(xy, text, fill=fill, font=font, anchor=anchor)
            return
        key = (text, font.size, float(xy[0]), float(xy[1]), anchor)
        hit = self._text_cache.get(key)
        if hit is None:
            if len(self._text_cache) >= 256:  # a long run of changing labels: start again
                self._text_cache.clear()
            hit = self._text_cache[key] = _text_mask(text, font, xy, anchor)
        mask, at = hit
        out.paste(fill, (at[0], at[1], at[0] + mask.width, at[1] + mask.height), mask)

    def _draw_text(self, out: Image.Image, trial, time_s, err_mm, scenario, label, hw, error_trace) -> None:
        from PIL import ImageDraw

        lay, C = self.layout, COLORS
        d = ImageDraw.Draw(out)
        x0, y0, x1, y1 = lay.text_box
        tb = y1 - y0
        parts = []
        if trial is not None:
            parts.append(f"trial {trial}")
        if time_s is not None:
            parts.append(f"t = {time_s:.3f} s")
        parts.append(f"|x - x_d| = {_fmt_mm(err_mm)} mm")
        avail = (x1 - x0) - 0.4 * tb
        if tb >= 36:
            extra = ([f"scenario: {scenario}"] if scenario else []) + ([label] if label else [])
            d.text((x0 + 0.25 * tb, y0 + 0.08 * tb), "   ".join(parts), font=_fit_font("   ".join(parts), 0.4 * tb, avail),
                   fill=C["text"])
            self._text(out, (x0 + 0.25 * tb, y0 + 0.58 * tb), "   ".join(extra),
                       _fit_font("   ".join(extra), 0.29 * tb, avail), C["text_dim"])
        else:
            line = " · ".join(parts + [v for v in (scenario, label) if v])
            d.text((x0 + 0.2 * tb, y0 + 0.18 * tb), line, font=_fit_font(line, 0.55 * tb, avail), fill=C["text"])
        ix0, iy0, ix1, iy1 = lay.inset_box
        fs = _font(max(8, round(0.075 * (ix1 - ix0))))
        self._text(out, (ix0 + 4, iy0 + 3), f"tip ±{hw:g} mm", fs, C["text_dim"])
        n = ix1 - ix0 - 2
        self._text(out, (ix0 + 1 + 0.06 * n, iy1 - 1 - 0.07 * n - 3), f"{hw / 5:g} mm", fs, C["text"], anchor="lb")
        if lay.plot_box is not None and error_trace is not None and len(np.ravel(error_trace[0])) >= 2:
            px0, py0, px1, py1 = lay.plot_box
            fp = _font(max(8, round(min(0.14 * (py1 - py0), 0.07 * (px1 - px0)))))
            self._text(out, (px0 + 4, py0 + 3), f"|x - x_d| (0-{self._plot_ymax:g} mm)", fp, C["text_dim"])
            self._text(out, (px1 - 4, py1 - 3), f"{self.period_s:g} s", fp, C["text_dim"], anchor="rb")


def draw_frame(joints_xy: np.ndarray, desired_path_xy: np.ndarray, traced_path_xy: np.ndarray | None = None,
               desired_xy: np.ndarray | None = None, *, size: Sequence[int] = DEFAULT_SIZE,
               fit_xy: np.ndarray | None = None, period_s: float = 2.0, **text: Any) -> np.ndarray:
    """One frame ``(H, W, 3)`` uint8 (a pure function; builds an :class:`ArmRenderer` each call).

    The view fits the desired path, the base, the given arm pose and ``fit_xy``. ``text``: the
    keywords ``trial``, ``time_s``, ``scenario``, ``label``, ``error_trace`` of :meth:`ArmRenderer.frame`.
    """
    joints = np.asarray(joints_xy, dtype=np.float64).reshape(3, 2)
    fit = joints if fit_xy is None else np.concatenate([joints, np.asarray(fit_xy, dtype=np.float64).reshape(-1, 2)])
    return ArmRenderer(desired_path_xy, size=size, fit_xy=fit, period_s=period_s).frame(
        joints, traced_path_xy, desired_xy, **text)


def side_by_side(frames: Sequence[np.ndarray], separator_px: int = 2) -> np.ndarray:
    """Frames of one height next to each other (same total width), with a dark separator line."""
    out = np.concatenate([np.asarray(f) for f in frames], axis=1)
    x = 0
    for f in frames[:-1]:
        x += f.shape[1]
        lo = max(0, x - separator_px // 2)
        out[:, lo:lo + separator_px] = COLORS["border"]
    return out


def reference_arm_points(l1: float, q_d: np.ndarray, tip_xy: np.ndarray, samples: int = 120) -> np.ndarray:
    """Points along both links over a reference (``q_d (n, 2)`` rad, ``tip_xy (n, 2)`` m), for the layout."""
    idx = np.linspace(0, len(q_d) - 1, min(samples, len(q_d))).astype(int)
    q = np.asarray(q_d)[idx]
    elbow = l1 * np.stack([np.cos(q[:, 0]), np.sin(q[:, 0])], axis=1)
    joints = np.stack([np.zeros_like(elbow), elbow, np.asarray(tip_xy)[idx]], axis=1)
    return _segment_points(joints)


class SimView:
    """Frames of arm ``b`` of a :class:`~dolc_gym.sim.BatchSim`: what both environments render.

    The traced path and the error plot come from the recorded series when the sim records
    (``record=True``); otherwise from the states seen at earlier :meth:`frame` calls of the trial.
    Rendering the same state twice returns the same (cached) array.
    """

    def __init__(self, sim: Any, size: Sequence[int] = DEFAULT_SIZE, label: str | None = None) -> None:
        self.sim = sim
        ref = sim.reference()
        tip = ref["x_d"]
        self._ref_x = tip
        l1 = float(sim.base_params[0].l1)
        fit = reference_arm_points(l1, ref["q_d"], tip)
        self.renderer = ArmRenderer(tip, size=size, fit_xy=fit, period_s=sim.settings.task.period_s)
        self.scenario = sim.settings.scenario.name
        self.label = label
        self._key: tuple | None = None
        self._frame: np.ndarray | None = None
        self._trail_key: tuple | None = None
        self._trail: list[tuple[float, float, float, float]] = []  # t, x, y, |e|

    def frame(self, b: int, trial_index: int) -> np.ndarray:
        """The frame of arm ``b`` now (trial number shown as ``trial_index + 1``)."""
        sim = self.sim
        key = (b, int(trial_index), sim.state_key(b))
        if key == self._key and self._frame is not None:
            return self._frame
        k = int(sim.sample_index[b])
        joints = sim.arm_points(b)
        tip = joints[2]
        ref_x = self._ref_x
        xd = ref_x[min(k, len(ref_x) - 1)]
        dt = sim.settings.sim_dt
        traced = sim.tip_path(b)
        if traced is not None:
            errs = np.hypot(*(traced - ref_x[:k + 1]).T)
            trace = (np.arange(k + 1) * dt, errs)
        else:
            tkey = (b, int(trial_index))
            if tkey != self._trail_key or (self._trail and k * dt < self._trail[-1][0]):
                self._trail_key, self._trail = tkey, []
            e = float(np.hypot(*(tip - xd)))
            if not self._trail or self._trail[-1][0] != k * dt:
                self._trail.append((k * dt, float(tip[0]), float(tip[1]), e))
            tr = np.array(self._trail)
            traced = tr[:, 1:3]
            trace = (tr[:, 0], tr[:, 3])
        self._frame = self.renderer.frame(joints, traced, xd, trial=int(trial_index) + 1, time_s=k * dt,
                                          scenario=self.scenario, label=self.label, error_trace=trace)
        self._key = key
        return self._frame


#: Frame rate (frames per second of simulated time) aimed at by the default ``render_every``.
TARGET_FPS = 50.0


def render_timing(control_dt: float, render_every: int | None = None) -> tuple[int, float]:
    """``(render_every, render_fps)`` with ``render_fps * render_every * control_dt == 1`` (real time).

    ``render_every`` (agent steps per frame) defaults to the one giving the frame rate nearest
    :data:`TARGET_FPS` (at least 1): 20 at 1 kHz, 2 at 100 Hz, 1 at 50 Hz or slower.
    """
    if render_every is None:
        render_every = max(1, round(1.0 / (TARGET_FPS * control_dt)))
    elif isinstance(render_every, bool) or not isinstance(render_every, (int, np.integer)) or render_every < 1:
        raise ValueError(f"render_every must be a positive integer (agent steps per frame), got {render_every!r}")
    fps = round(1.0 / (control_dt * int(render_every)), 9)
    return int(render_every), (int(fps) if float(fps).is_integer() else fps)
