"""An animated GIF of the arm moving inside the box, with x_d, x_r and the force arrow (pillow only).

Frames are drawn with :mod:`PIL.ImageDraw` at twice the final size and downsampled (anti-aliasing), one frame per
0.1 s of simulated time by default (played in real time), at most ``max_frames`` frames.

The arm is drawn when its joint positions are known: the builtin two-link arm's elbow follows from q and the
end-effector position (elbow = x − l_2[cos(q_1+q_2), sin(q_1+q_2)], base = elbow − l_1[cos q_1, sin q_1]); any robot
exposing ``joint_positions(q) -> (..., k, 3)`` (base-frame points from the base to the end-effector) is drawn the same
way. Otherwise only the end-effector and its path are drawn. For n = 3 two views are drawn side by side: the x_1–x_2
plane (top) and the x_1–x_3 plane (side).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["make_animation", "arm_points"]

SS = 2  # supersampling factor


def _axes(df: pd.DataFrame, stem: str) -> np.ndarray:
    cols = [c for c in df.columns if c.startswith(stem + "_") and c[len(stem) + 1 :].isdigit()]
    cols.sort(key=lambda c: int(c[len(stem) + 1 :]))
    return df[cols].to_numpy(dtype=float)


def arm_points(summary: dict, data: pd.DataFrame, robot: Any = None) -> np.ndarray | None:
    """Joint positions in task coordinates, shape (N, k, n) from the base to the end-effector, or None.

    Parameters
    ----------
    summary : dict
        The run's summary (its ``scenario`` says which robot).
    data : DataFrame
        Time series with q_i and x_i.
    robot : Robot, optional
        A built robot; used when it has ``joint_positions``.
    """
    sc = summary.get("scenario") or {}
    rob = sc.get("robot") or {}
    q, x = _axes(data, "q"), _axes(data, "x")
    if rob.get("kind") == "twolink":
        l1, l2 = (float(v) for v in rob.get("lengths", (0.3, 0.3)))
        q1, q12 = q[:, 0], q[:, 0] + q[:, 1]
        elbow = x - l2 * np.stack([np.cos(q12), np.sin(q12)], axis=-1)
        base = elbow - l1 * np.stack([np.cos(q1), np.sin(q1)], axis=-1)
        return np.stack([base, elbow, x], axis=1)
    if robot is not None and hasattr(robot, "joint_positions"):
        try:
            pts = np.asarray(robot.joint_positions(q), dtype=float)
        except Exception:  # noqa: BLE001 - drawing falls back to the end-effector path
            return None
        n = x.shape[1]
        if pts.shape[-1] != n:
            pts = pts[..., list(getattr(robot, "task_axes", range(n)))]
        # express in task coordinates: the last point is the end-effector, whose task position is x
        return pts - (pts[:, -1:, :] - x[:, None, :])
    return None


def _walls(summary: dict) -> list[dict]:
    """The run's ``[[environment]]`` walls (as given: the task frame)."""
    return [e for e in (summary.get("scenario") or {}).get("environment") or [] if e.get("kind") == "wall"]


def _font(size: int):
    from PIL import ImageFont

    for name in ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"):
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # pillow < 10.1
        return ImageFont.load_default()


def make_animation(
    summary: dict,
    data: pd.DataFrame,
    path: Path,
    robot: Any = None,
    frame_dt: float = 0.1,
    max_frames: int = 400,
    size: int = 460,
) -> Path:
    """Write the GIF of a run.

    Parameters
    ----------
    summary : dict
    data : DataFrame
        Output samples.
    path : Path
        The GIF to write.
    robot : Robot, optional
        For robots other than the builtin two-link: drawn if it exposes ``joint_positions``.
    frame_dt : float
        Simulated seconds per frame (played at 1/frame_dt frames per second, real time).
    max_frames : int
        Upper bound of the number of frames (frame_dt grows for long runs).
    size : int
        Height of a view in pixels.
    """
    from PIL import Image, ImageDraw

    t = data["t"].to_numpy(dtype=float)
    x, xr, xd, fe = _axes(data, "x"), _axes(data, "x_r"), _axes(data, "x_d"), _axes(data, "f_e")
    n = x.shape[1]
    from blfrun.output.figures import task_box

    box = task_box(summary, n)  # [lo, hi] in the task frame of x (docs/report.md, "Coordinate frame")
    pts = arm_points(summary, data, robot)
    views = [(0, 1)] if n == 2 else [(0, 1), (0, 2)]
    dt = max(frame_dt, (t[-1] - t[0]) / max_frames) if len(t) > 1 else frame_dt
    frames_t = np.arange(t[0], t[-1] + 1e-12, dt) if len(t) > 1 else t[:1]
    idx = np.clip(np.searchsorted(t, frames_t), 0, len(t) - 1)
    fmax = float(np.nanmax(np.linalg.norm(fe, axis=1))) if fe.size else 0.0
    W, H = size * len(views) * SS, (size + 40) * SS
    font, small = _font(15 * SS), _font(12 * SS)

    # one world→pixel map per view, covering the box and the arm
    maps = []
    for a, b in views:
        lo, hi = box.lo[[a, b]], box.hi[[a, b]]
        if pts is not None:
            P = pts[:, :, [a, b]].reshape(-1, 2)
            lo, hi = np.minimum(lo, np.nanmin(P, axis=0)), np.maximum(hi, np.nanmax(P, axis=0))
        span = float(max(hi - lo)) * 1.3
        centre = 0.5 * (lo + hi)
        maps.append((a, b, centre, span))

    def px(view: int, p: np.ndarray) -> tuple[float, float]:
        a, b, centre, span = maps[view]
        s = size * SS / span
        u = (view * size + size / 2) * SS + (p[a] - centre[0]) * s
        v = (size / 2 + 40) * SS - (p[b] - centre[1]) * s
        return float(u), float(v)

    axis = np.arange(n)
    from blfrun.output.figures import wall_shape

    walls = [[wall_shape(e, n, a, b, span) for e in _walls(summary)] for a, b, _c, span in maps]
    frames = []
    for j in idx:
        im = Image.new("RGB", (W, H), "white")
        d = ImageDraw.Draw(im)
        for vi, (a, b) in enumerate(views):
            for shape in walls[vi]:  # the wall's side shaded, its plane a grey line (as in the path figure)
                if shape is not None:
                    line, side = shape
                    d.polygon([px(vi, p) for p in side], fill=(232, 232, 232))
                    d.line([px(vi, p) for p in line], fill=(90, 90, 90), width=2 * SS)
            c0, c1 = px(vi, np.where(axis == a, box.lo, box.hi)), px(vi, np.where(axis == a, box.hi, box.lo))
            d.rectangle([c0, c1], outline=(0, 0, 0), width=2 * SS)  # (lo_a, hi_b) top left, (hi_a, lo_b)
            d.line([px(vi, p) for p in xd[:: max(1, len(xd) // 600)]], fill=(170, 190, 240), width=SS)
            trail = x[max(0, j - int(round(4.0 / max(t[1] - t[0], 1e-9)) if len(t) > 1 else 0)) : j + 1]
            if len(trail) > 1:
                d.line([px(vi, p) for p in trail], fill=(140, 140, 140), width=SS)
            if pts is not None:
                chain = [px(vi, p) for p in pts[j]]
                d.line(chain, fill=(70, 70, 80), width=6 * SS, joint="curve")
                for c in chain[:-1]:
                    d.ellipse([c[0] - 5 * SS, c[1] - 5 * SS, c[0] + 5 * SS, c[1] + 5 * SS], fill=(40, 40, 40))
            c = px(vi, x[j])
            d.ellipse([c[0] - 7 * SS, c[1] - 7 * SS, c[0] + 7 * SS, c[1] + 7 * SS], outline=(0, 0, 0), width=2 * SS)
            for p, col in ((xd[j], (31, 79, 209)), (xr[j], (214, 32, 32))):
                c = px(vi, p)
                d.ellipse([c[0] - 4 * SS, c[1] - 4 * SS, c[0] + 4 * SS, c[1] + 4 * SS], fill=col)
            if fmax > 0 and np.linalg.norm(fe[j]) > 1e-9 * fmax:
                a_, b_, _, span = maps[vi]
                tip = x[j] + fe[j] / fmax * 0.16 * span
                c, e = px(vi, x[j]), px(vi, tip)
                d.line([c, e], fill=(30, 150, 60), width=3 * SS)
                ang = np.arctan2(e[1] - c[1], e[0] - c[0])
                for s_ in (0.45, -0.45):
                    d.line([e, (e[0] - 12 * SS * np.cos(ang + s_), e[1] - 12 * SS * np.sin(ang + s_))],
                           fill=(30, 150, 60), width=3 * SS)  # fmt: skip
            if n == 3:
                d.text(((vi * size + 8) * SS, (H - 22 * SS)), f"x{a + 1}–x{b + 1} plane", fill=(60, 60, 60), font=small)
        d.text((8 * SS, 8 * SS), f"t = {t[j]:6.2f} s", fill=(0, 0, 0), font=font)
        legend = [("x", (0, 0, 0)), ("x_r", (214, 32, 32)), ("x_d", (31, 79, 209)), ("f_e", (30, 150, 60))]
        u = W - 250 * SS
        for name, col in legend:
            if name == "x":
                d.ellipse([u, 13 * SS, u + 11 * SS, 24 * SS], outline=col, width=2 * SS)
            else:
                d.ellipse([u + 1 * SS, 14 * SS, u + 10 * SS, 23 * SS], fill=col)
            d.text((u + 13 * SS, 10 * SS), name, fill=(0, 0, 0), font=small)
            u += 60 * SS
        im = im.resize((W // SS, H // SS), Image.LANCZOS)
        frames.append(im.quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(round(dt * 1000)), loop=0)
    return path
