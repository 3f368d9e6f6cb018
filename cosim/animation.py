"""The animation of a run (GIF): the arms and the object over the run, rendered from saved results.

As :mod:`cosim.figures` (which draws the PNGs), it reads what the recorder wrote,
so ``tentacle-cosim plot DIR`` renders it again without re-running.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from cosim.figures import agg_figure
from cosim.saved_run import Results


def _arm_frames(r: Results, j: int, rows: np.ndarray) -> np.ndarray:
    """The base and element ends of arm ``j`` at the samples ``rows``: shape ``(len(rows), n_segments + 1, 2)``."""
    n = int(r.meta.get("n_segments", 7))
    delta = float(r.meta.get("delta", 0.06))
    base = np.array(r.meta.get("bases", [[0.0, 0.0]] * 4)[j - 1], dtype=float)
    q = np.stack([r[f"plant.arm{j}.q[{i}]"][rows] for i in range(1, n + 1)], axis=1)
    ends = base + np.cumsum(delta * np.stack([np.cos(q), np.sin(q)], axis=2), axis=1)
    return np.concatenate([np.broadcast_to(base, (len(rows), 1, 2)), ends], axis=1)


def _arm_points(r: Results, j: int, k: int) -> np.ndarray:
    """The base and element ends of arm ``j`` at the sample ``k``: shape ``(n_segments + 1, 2)``."""
    return _arm_frames(r, j, np.array([k]))[0]


class AnimationFrames:
    """The moving artists of :func:`animation_figure` and how to pose them for frame ``f``."""

    def __init__(self, artists: list[Any], draw: Any, count: int) -> None:
        self.artists, self.draw, self.count = artists, draw, count


#: The animation's frames and their rate: 40 at 6 a second play the run in the 6.7 s that 80 at 12 did, for half
#: the cost (0.35-0.4 s of CPU instead of 0.65-0.7 s, measured on the default run: a frame costs 4-5 ms, most
#: of it its title's text, which no blitting saves).
ANIMATION_FRAMES, ANIMATION_FPS = 40, 6


def animation_figure(r: Results, frames: int = ANIMATION_FRAMES) -> tuple[Figure, AnimationFrames]:
    """The arms and the object over the run: arms labelled at their bases, axes cropped to what moves."""
    n_arms = int(r.meta.get("n_arms", 2))
    length = float(r.meta.get("object_length", 0.2))
    idx = np.linspace(0, len(r.t) - 1, min(frames, len(r.t))).astype(int)
    # the crop holds the arms at every sample, not only at the frames': the same axes for any number of frames
    arms_anywhere = [_arm_frames(r, j, np.arange(len(r.t))) for j in range(1, n_arms + 1)]
    arm_frames = [points[idx] for points in arms_anywhere]
    obj = np.c_[r["plant.object.x"], r["plant.object.z"]]
    half = 0.5 * length * np.c_[np.cos(r["plant.object.phi"]), np.sin(r["plant.object.phi"])]
    allpts = np.vstack([*(points.reshape(-1, 2) for points in arms_anywhere), obj + half, obj - half,
                        np.c_[r["trajectory.object.x_d"], r["trajectory.object.z_d"]]])
    margin = 0.03
    lo, hi = allpts.min(axis=0) - margin, allpts.max(axis=0) + margin
    lo[1] -= 0.03  # room for the base labels
    # the axes box has the data's aspect ratio, the figure fits around it: no white space to crop
    ax_w = 5.0
    ax_h = ax_w * (hi[1] - lo[1]) / (hi[0] - lo[0])
    left, bottom, top, right = 0.75, 0.55, 0.6, 0.15
    fig_w, fig_h = ax_w + left + right, ax_h + bottom + top
    fig = agg_figure((fig_w, fig_h))
    ax = fig.add_axes((left / fig_w, bottom / fig_h, ax_w / fig_w, ax_h / fig_h))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.plot(r["trajectory.object.x_d"], r["trajectory.object.z_d"], "k:", lw=0.8, label="desired object path")
    colors = ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    arms, bases = [], []
    for j in range(1, n_arms + 1):
        color = colors[(j - 1) % 4]
        base = arm_frames[j - 1][0, 0]
        arms.append(ax.plot([], [], "o-", ms=3, lw=2, color=color, label=f"arm {j}")[0])
        # the bases and their labels are drawn each frame after the arms, which must not cover them
        bases.append(ax.plot(base[0], base[1], "s", ms=9, color="0.2", zorder=5, gid=f"base{j}")[0])
        bases.append(ax.annotate(f"arm {j} base", base, xytext=(0, -11), textcoords="offset points", ha="center",
                                 va="top", fontsize=8, color=color, zorder=6,
                                 bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1}))
    body, = ax.plot([], [], "-", color="k", lw=5, solid_capstyle="butt", label="object")
    fig.legend(fontsize=7, loc="upper center", ncol=n_arms + 2, bbox_to_anchor=(0.5, 1.0), frameon=False)
    title = ax.set_title("", fontsize=10)

    def draw(f: int) -> list[Any]:
        k = idx[f]
        for line, points in zip(arms, arm_frames, strict=True):
            line.set_data(points[f, :, 0], points[f, :, 1])
        cx, cz, phi = r["plant.object.x"][k], r["plant.object.z"][k], r["plant.object.phi"][k]
        d = 0.5 * length * np.array([np.cos(phi), np.sin(phi)])
        body.set_data([cx - d[0], cx + d[0]], [cz - d[1], cz + d[1]])
        title.set_text(f"t = {r.t[k]:.2f} s")
        return [*arms, body, title]

    draw(0)
    moving = sorted([*arms, body, *bases, title], key=lambda a: a.get_zorder())
    return fig, AnimationFrames(moving, draw, len(idx))


def _gif_palette(samples: list[np.ndarray], colors: int = 128) -> np.ndarray:
    """``colors`` RGB entries for the frames like ``samples``: white and black exactly, the rest by median cut."""
    from PIL import Image

    strip = Image.fromarray(np.concatenate(samples, axis=0))
    cut = strip.quantize(colors=colors - 2, method=Image.Quantize.MEDIANCUT).getpalette()[:3 * (colors - 2)]
    return np.vstack([[255, 255, 255], [0, 0, 0], np.reshape(cut, (-1, 3))]).astype(np.uint8)


class _PaletteLookup:
    """Index of the palette entry nearest (Euclidean RGB) to each of n :func:`_packed` pixels, colours remembered.

    A table over all 2^24 colours (16 MB) holds the index of each colour met so
    far; a frame's new colours are matched against the palette, the rest looked up.
    """

    _UNKNOWN = 255  # a palette has at most 254 entries here

    def __init__(self, palette: np.ndarray) -> None:
        if len(palette) >= self._UNKNOWN:
            raise ValueError(f"palette: expected fewer than {self._UNKNOWN} entries, got {len(palette)}")
        self.palette = palette.astype(np.int32)
        self.table = np.full(1 << 24, self._UNKNOWN, dtype=np.uint8)

    def __call__(self, pixels: np.ndarray) -> np.ndarray:
        """Palette indices of ``pixels``, each a :func:`_packed` uint32 (its alpha byte is ignored)."""
        key = pixels & _RGB_MASK
        index = self.table[key]
        unknown = index == self._UNKNOWN
        if unknown.any():
            new = np.unique(key[unknown])
            rgb = _unpacked(new).astype(np.int32)
            d = ((rgb[:, None, :] - self.palette[None, :, :]) ** 2).sum(axis=2)
            self.table[new] = d.argmin(axis=1).astype(np.uint8)
            index = self.table[key]
        return index


#: The RGB bytes of a :func:`_packed` pixel (little-endian: R is the lowest byte, A the highest).
_RGB_MASK = np.uint32(0x00FFFFFF)


def _packed(rgba: Any) -> np.ndarray:
    """An (h, w, 4) uint8 RGBA buffer as an (h, w) uint32 array (a copy): one number per pixel."""
    a = np.array(rgba, dtype=np.uint8, copy=True)
    return a.view("<u4")[..., 0]


def _unpacked(packed: np.ndarray) -> np.ndarray:
    """The RGB bytes of :func:`_packed` pixels: shape ``packed.shape + (3,)``, uint8."""
    return np.ascontiguousarray(packed, dtype="<u4")[..., None].view(np.uint8)[..., :3]


def animate(r: Results, out: Path, frames: int = ANIMATION_FRAMES, fps: int = ANIMATION_FPS) -> Path:
    """GIF of the arms and the object (``animation.gif``); see :func:`animation_figure`.

    The still part (axes, grid, path, legend) is drawn once; each frame restores
    it and draws only the arms, the object, the bases and the time (blitting).
    The base labels do not move: they are drawn once, and each frame pastes their
    boxes back over the arms. All frames share one palette (white, black and a
    median cut of the first, middle and last frame); only the pixels a frame drew
    are mapped to it, through a table of the colours met so far (:func:`write_gif`
    then keeps of each frame what changed). A frame costs a few milliseconds
    instead of a full figure render.
    """
    from matplotlib.text import Annotation

    fig, anim = animation_figure(r, frames)
    labels = [a for a in anim.artists if isinstance(a, Annotation)]
    moving = [a for a in anim.artists if not isinstance(a, Annotation)]
    for artist in anim.artists:
        artist.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    still_rgba = np.asarray(canvas.buffer_rgba()).copy()
    renderer = canvas.get_renderer()
    for label in labels:
        fig.draw_artist(label)
    label_boxes = [canvas.copy_from_bbox(label.get_bbox_patch().get_window_extent(renderer).padded(1))
                   for label in labels]
    rgba_frames = []  # each pixel as one uint32 (R, G, B, A bytes): a frame compares in one pass
    for f in range(anim.count):
        canvas.restore_region(background)
        anim.draw(f)
        for artist in moving:
            fig.draw_artist(artist)
        for box in label_boxes:
            canvas.restore_region(box)
        rgba_frames.append(_packed(canvas.buffer_rgba()))
    rgb = [_unpacked(rgba_frames[k]) for k in (0, len(rgba_frames) // 2, -1)]
    palette = _gif_palette(rgb)
    lookup = _PaletteLookup(palette)
    still_packed = _packed(still_rgba)
    still_index = lookup(still_packed.ravel()).reshape(still_packed.shape)
    indexed = []
    for packed in rgba_frames:
        index = still_index.copy()
        moved = packed != still_packed  # only what the frame drew differs from the still part
        index[moved] = lookup(packed[moved])
        indexed.append(index)
    return write_gif(out / "animation.gif", palette, indexed, fps)


def write_gif(path: Path, palette: np.ndarray, frames: list[np.ndarray], fps: int) -> Path:
    """Write ``frames`` (palette indices, uint8) with ``palette`` (RGB rows) as a looping GIF at ``path``.

    A frame after the first holds only what changed: its other pixels are a
    transparent entry added to the palette (the viewer keeps the frame before),
    which compresses to almost nothing, and the encoder crops each frame to where
    it differs from the one before. It is what Pillow's ``optimize`` does, but at a
    fraction of its cost (0.08 s instead of 0.3 s for the default run's 80 frames,
    measured: Pillow compares and remaps every frame in RGBA), for the same
    decoded frames and a file 10 % larger (a palette per frame).
    """
    from PIL import Image

    unchanged = len(palette)  # the transparent entry
    colours = np.vstack([palette, [[255, 255, 255]]]).astype(np.uint8).ravel().tolist()
    images, previous = [], None
    for index in frames:
        shown = index if previous is None else np.where(index == previous, np.uint8(unchanged), index)
        previous = index
        im = Image.fromarray(shown, mode="P")
        im.putpalette(colours)
        images.append(im)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps),
                       loop=0, optimize=False, transparency=unchanged)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
