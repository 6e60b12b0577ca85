"""Pictures of poses: skeleton animations and the plots of the benchmark (SPEC 7).

Everything here needs the optional ``render`` extra (``pip install personalize[render]``, i.e.
matplotlib and imageio); it is imported inside the functions, so ``import personalize.render``
works without it and a call raises :class:`RenderDependencyError` saying what to install.
Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no change to the global
backend), so rendering works headless and leaves a user's matplotlib state alone.

Poses are ``(T, 52, 2)`` PATS-normalized keypoints (SPEC 2.1) at 15 fps, either neck-relative or
with the absolute neck position PATS keeps in joint 0 (it is dropped: everything is drawn
neck-relative). PATS coordinates grow downwards like image rows; the y axis is flipped so that
figures are upright.

- :func:`render_animation` — skeleton animation (GIF, or MP4 with an ffmpeg encoder), optionally
  side by side with the truth.
- :func:`hand_heatmap` — "visual histograms": where each wrist goes, per speaker, next to the
  truth (the numbers, without matplotlib: :func:`hand_histograms`).
- :func:`speed_histogram` — distributions of average joint speed, generated versus real.
- :func:`forgetting_plot` — ``(1 - forgetting)`` % curves across experiences
  (:func:`personalize.metrics.forgetting_curve`).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from personalize.data.poses import (
    FPS,
    LHAND_ROOT,
    LWRIST,
    PARENTS,
    RHAND_ROOT,
    RWRIST,
    as_joints,
    check_finite,
    neck_relative,
)
from personalize.errors import ConfigError, PersonalizeError, PoseError

__all__ = [
    "HandHistograms",
    "RenderDependencyError",
    "forgetting_plot",
    "hand_heatmap",
    "hand_histograms",
    "render_animation",
    "speed_histogram",
]

_RIGHT = "#1f6fb4"  # the speaker's right side (RShoulder..RWrist, right hand)
_LEFT = "#d0452b"  # the speaker's left side
_FACE = "#c8c8c8"  # neck → nose → eyes: masked joints, not predicted by the model
_NECK = "#555555"
_ANIMATION_FORMATS = (".gif", ".mp4")
_HEATMAP_JOINTS = {"wrist": (LWRIST, RWRIST), "hand_root": (LHAND_ROOT, RHAND_ROOT)}


class RenderDependencyError(PersonalizeError, ImportError):
    """An optional rendering dependency (matplotlib, imageio, an ffmpeg encoder) is missing."""


# ----------------------------------------------------------------------------- helpers


def _require_matplotlib() -> Any:
    """Import matplotlib or explain how to install it."""
    try:
        import matplotlib
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401
    except ImportError as err:
        raise RenderDependencyError(
            f"rendering needs matplotlib ({err}); install it with: pip install personalize[render]"
        ) from None
    return matplotlib


def _new_figure(width_px: float, height_px: float, dpi: float = 100.0) -> Any:
    """A matplotlib Figure on its own Agg canvas."""
    _require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _pose_array(poses: Any, what: str, clip: bool = False) -> np.ndarray:
    """Validated neck-relative float64 poses; ``clip`` requires exactly ``(T, 52, 2)``."""
    if hasattr(poses, "detach") and hasattr(poses, "cpu"):
        poses = poses.detach().cpu().numpy()
    try:
        joints = as_joints(np.asarray(poses))
    except PoseError as err:
        raise PoseError(f"{what}: {err}") from None
    if clip and joints.ndim != 3:
        raise PoseError(f"{what} have shape {joints.shape}; expected one clip of shape (T, 52, 2)")
    if joints.size == 0:
        raise PoseError(f"{what} are empty (shape {joints.shape}); need at least one frame")
    check_finite(joints.reshape(-1, 52, 2), what)
    return neck_relative(joints).astype(np.float64)


def _pose_dict(poses_by_name: Mapping[str, Any], what: str) -> dict[str, np.ndarray]:
    """Validated ``{name: (N, 52, 2)}`` frames."""
    if not isinstance(poses_by_name, Mapping) or not poses_by_name:
        raise PoseError(f"{what} must be a non-empty dict of name → poses, got {poses_by_name!r}")
    return {
        str(name): _pose_array(value, f"{what}[{name!r}]").reshape(-1, 52, 2)
        for name, value in poses_by_name.items()
    }


def _output_path(out_path: str | Path, allowed: Sequence[str] | None = None) -> Path:
    """The output path, its folder created, its extension checked."""
    path = Path(out_path)
    suffix = path.suffix.lower()
    if allowed is not None and suffix not in allowed:
        raise ConfigError(
            f"cannot write {path.name!r}: the extension {suffix or '(none)'!r} is not one of "
            f"{', '.join(allowed)}"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _bones() -> tuple[list[tuple[int, int]], list[str], list[float]]:
    """Parent → child pairs of the skeleton with their colors and line widths."""
    pairs, colors, widths = [], [], []
    for child, parent in enumerate(PARENTS):
        if parent < 0:
            continue
        if child in (7, 8, 9):
            color, width = _FACE, 1.5
        elif child in (1, 4):
            color, width = _NECK, 3.0
        elif child in (2, 3):
            color, width = _RIGHT, 3.0
        elif child in (5, 6):
            color, width = _LEFT, 3.0
        elif child >= RHAND_ROOT:
            color, width = _RIGHT, 1.0
        else:
            color, width = _LEFT, 1.0
        pairs.append((parent, child))
        colors.append(color)
        widths.append(width)
    return pairs, colors, widths


def _square_limits(
    points: np.ndarray, pad: float = 0.08, *, exact: np.ndarray | None = None
) -> tuple[float, float, float, float]:
    """``(x0, x1, y0, y1)`` of a square box around most of ``points`` and all of ``exact``.

    ``points`` (``(..., 2)``, usually generated poses) are bounded robustly (0.5 to 99.5th
    percentile), so a few wild frames do not shrink the picture; every one of the ``exact``
    points (the truth) lies inside, so what really happened is never cut at the panel edge.
    """
    flat = points.reshape(-1, 2)
    lo = np.percentile(flat, 0.5, axis=0)
    hi = np.percentile(flat, 99.5, axis=0)
    if exact is not None and exact.size:
        sure = exact.reshape(-1, 2)
        lo, hi = np.minimum(lo, sure.min(axis=0)), np.maximum(hi, sure.max(axis=0))
    lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)  # keep the neck in view
    center = (lo + hi) / 2.0
    half = max(float((hi - lo).max()) / 2.0, 1.0) * (1.0 + pad)
    return center[0] - half, center[0] + half, center[1] - half, center[1] + half


def _style_pose_axes(ax: Any, limits: tuple[float, float, float, float]) -> None:
    """Equal aspect, no ticks, y growing downwards (image coordinates) so poses stand upright."""
    x0, x1, y0, y1 = limits
    ax.set_xlim(x0, x1)
    ax.set_ylim(y1, y0)  # flipped: PATS y grows downwards
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_color("#dddddd")


# ----------------------------------------------------------------------------- animation


def render_animation(
    poses: Any,
    out_path: str | Path,
    *,
    truth: Any | None = None,
    fps: float = FPS,
    title: str | None = None,
    size: int = 320,
) -> Path:
    """Render a skeleton animation to a GIF, or an MP4 when an ffmpeg encoder is installed.

    Bones follow :data:`~personalize.data.poses.PARENTS`: the speaker's right side in blue, the
    left in red, hands thinner, the masked neck-nose-eyes bones light grey. With ``truth`` the
    frames show "generated | ground truth" side by side on the same axes limits.

    Args:
        poses: ``(T, 52, 2)`` generated poses, PATS-normalized (the neck's absolute position,
            if present, is ignored), at ``fps``.
        out_path: ``.gif`` or ``.mp4`` file to write (its folder is created). GIF frame delays
            are stored in 1/100 s, so 15 fps plays at about 14.3 fps.
        truth: optional ``(T, 52, 2)`` true poses drawn to the right; default ``None``.
        fps: frames per second of the poses and of the output; default 15.
        title: optional text above the panels; default ``None``.
        size: side of each square panel in pixels, rounded up to even; default 320.

    Returns:
        The path written.

    Raises:
        PoseError: on a bad shape, NaNs, or ``truth`` of another shape.
        ConfigError: on an unsupported extension, ``fps <= 0`` or ``size < 64``.
        RenderDependencyError: when matplotlib (or, for .mp4, imageio-ffmpeg) is missing.
    """
    clip = _pose_array(poses, "poses", clip=True)
    panels = [("generated", clip)]
    if truth is not None:
        real = _pose_array(truth, "truth", clip=True)
        if real.shape != clip.shape:
            raise PoseError(
                f"truth has shape {real.shape} but poses have shape {clip.shape}; "
                "pass frame-aligned clips of the same length"
            )
        panels.append(("ground truth", real))
    if not fps > 0:
        raise ConfigError(f"fps must be positive, got {fps}")
    if int(size) < 64:
        raise ConfigError(f"size is the panel side in pixels and must be at least 64, got {size}")
    path = _output_path(out_path, _ANIMATION_FORMATS)
    _require_matplotlib()
    size = int(size) + int(size) % 2  # even frame sizes for H.264
    frames = _animation_frames(panels, fps=float(fps), title=title, size=size)
    if path.suffix.lower() == ".mp4":
        _write_mp4(frames, path, fps=float(fps))
    else:
        _write_gif(frames, path, fps=float(fps))
    return path


def _animation_frames(
    panels: list[tuple[str, np.ndarray]], *, fps: float, title: str | None, size: int
) -> Iterator[np.ndarray]:
    """Yield ``(H, W, 3)`` uint8 frames, redrawing only the moving artists of one figure."""
    from matplotlib.collections import LineCollection

    pairs, colors, widths = _bones()
    parent_idx = np.array([p for p, _ in pairs])
    child_idx = np.array([c for _, c in pairs])
    body = np.arange(7)  # neck, shoulders, elbows, wrists get dots
    truth = panels[1][1] if len(panels) > 1 else None  # the truth always fits in the frame
    limits = _square_limits(panels[0][1], exact=truth)
    labels = 20 if len(panels) > 1 else 0
    header = (28 if title else 0) + labels
    footer = 22
    height = size + header + footer
    fig = _new_figure(size * len(panels), height)
    fig.patch.set_facecolor("white")
    artists = []
    for k, (label, clip) in enumerate(panels):
        left = k / len(panels)
        ax = fig.add_axes((left, footer / height, 1 / len(panels), size / height))
        _style_pose_axes(ax, limits)
        if labels:
            top = (footer + size + labels / 2) / height
            fig.text(
                left + 0.5 / len(panels),
                top,
                label,
                ha="center",
                va="center",
                fontsize=10,
                color="#333333",
            )
        bones = LineCollection([], colors=colors, linewidths=widths, capstyle="round")
        bones.set_animated(True)
        ax.add_collection(bones)
        (dots,) = ax.plot([], [], "o", ms=3.5, color="#333333", animated=True)
        artists.append((ax, clip, bones, dots))
    if title:
        fig.text(0.5, 1 - 4 / height, title, ha="center", va="top", fontsize=11)
    clock = fig.text(
        0.01, 4 / height, "", ha="left", va="bottom", fontsize=8, color="#666666", animated=True
    )
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    total = panels[0][1].shape[0]
    for t in range(total):
        canvas.restore_region(background)
        for ax, clip, bones, dots in artists:
            frame = clip[t]
            bones.set_segments(np.stack([frame[parent_idx], frame[child_idx]], axis=1))
            dots.set_data(frame[body, 0], frame[body, 1])
            ax.draw_artist(bones)
            ax.draw_artist(dots)
        clock.set_text(f"t = {t / fps:5.2f} s   frame {t + 1}/{total}")
        fig.draw_artist(clock)
        yield np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _write_gif(frames: Iterator[np.ndarray], path: Path, *, fps: float) -> None:
    """Write frames as a looping GIF with one shared palette (Pillow comes with matplotlib)."""
    from PIL import Image

    images: list[Any] = []
    palette = None
    for rgb in frames:
        image = Image.fromarray(rgb, mode="RGB")
        if palette is None:
            palette = image.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
            images.append(palette)
        else:
            images.append(image.quantize(palette=palette, dither=Image.Dither.NONE))
    duration = max(int(round(100.0 / fps)), 1) * 10  # GIF delays are whole 1/100 s
    images[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=duration,
        loop=0,
        optimize=False,
    )


def _write_mp4(frames: Iterator[np.ndarray], path: Path, *, fps: float) -> None:
    """Stream frames to an H.264 MP4 through imageio's ffmpeg plugin."""
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError as err:
        raise RenderDependencyError(
            f"writing {path.name!r} needs an ffmpeg encoder ({err}); install it with "
            "pip install imageio imageio-ffmpeg, or save the animation as .gif"
        ) from None
    writer = imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=2)
    try:
        for rgb in frames:
            writer.append_data(rgb)
    finally:
        writer.close()


# ----------------------------------------------------------------------------- plots


@dataclass(frozen=True)
class HandHistograms:
    """The numbers behind :func:`hand_heatmap`: where each hand goes, per speaker and row.

    Attributes:
        rows: row labels, ``("generated",)`` or ``("generated", "truth")``.
        names: speakers (columns), in the order of ``poses_by_name``.
        limits: ``(x0, x1, y0, y1)``, the square box every panel shows (neck-relative units).
        edges_x: ``(bins + 1,)`` histogram bin edges along x.
        edges_y: ``(bins + 1,)`` bin edges along y.
        fractions: ``(rows, names, 2, bins, bins)`` fraction of a panel's frames in each bin, for
            the left then the right hand; the last two axes are (y bin, x bin), as an image. A
            hand's fractions sum to 1 less the share of its positions outside ``limits``.
        mean_poses: ``(rows, names, 52, 2)`` mean neck-relative pose of each panel.
        frames: ``(rows, names)`` number of frames pooled in each panel.
    """

    rows: tuple[str, ...]
    names: tuple[str, ...]
    limits: tuple[float, float, float, float]
    edges_x: np.ndarray
    edges_y: np.ndarray
    fractions: np.ndarray
    mean_poses: np.ndarray
    frames: np.ndarray

    @property
    def vmax(self) -> float:
        """Top of the shared color scale: the largest fraction of any bin (1.0 if all empty)."""
        return float(self.fractions.max()) or 1.0


def hand_histograms(
    poses_by_name: Mapping[str, Any],
    *,
    truth_by_name: Mapping[str, Any] | None = None,
    bins: int = 48,
    joint: str = "wrist",
) -> HandHistograms:
    """2D histograms of the hand positions of each speaker, as :func:`hand_heatmap` draws them.

    A pure function (no matplotlib): it validates the poses, picks one square box around the
    arms and hands of every panel (so the panels can be compared), and counts the left and
    right ``joint`` positions of each speaker over ``bins x bins`` cells of that box, as a
    fraction of the speaker's frames. The box holds every true position (shoulders, elbows and
    ``joint``), so the truth row is never cut at the panel edge; generated positions are bounded
    robustly (0.5 to 99.5th percentile), so a few wild frames cannot shrink every panel, and the
    ones left outside are not counted (that panel's fractions then sum to less than 1).

    Args:
        poses_by_name: ``{speaker: poses}``, each ``(..., 52, 2)`` PATS-normalized poses (all
            frames pooled).
        truth_by_name: optional ``{speaker: true poses}`` with the same keys: a second row.
        bins: histogram bins per axis; default 48.
        joint: ``"wrist"`` (joints 6 and 3, default) or ``"hand_root"`` (joints 10 and 31).

    Returns:
        a :class:`HandHistograms`.

    Raises:
        PoseError: on bad shapes or NaNs.
        ConfigError: on unknown ``joint``, ``bins < 2`` or ``truth_by_name`` with other keys.
    """
    generated = _pose_dict(poses_by_name, "poses_by_name")
    rows = [("generated", generated)]
    if truth_by_name is not None:
        truth = _pose_dict(truth_by_name, "truth_by_name")
        if set(truth) != set(generated):
            raise ConfigError(
                f"truth_by_name has speakers {sorted(truth)} but poses_by_name has "
                f"{sorted(generated)}; pass the same speakers"
            )
        rows.append(("truth", {name: truth[name] for name in generated}))
    if joint not in _HEATMAP_JOINTS:
        raise ConfigError(f"joint must be one of {sorted(_HEATMAP_JOINTS)}, got {joint!r}")
    if int(bins) < 2:
        raise ConfigError(f"bins must be at least 2, got {bins}")
    left, right = _HEATMAP_JOINTS[joint]
    arms = [left, right, 1, 2, 4, 5]  # wrists (or hand roots), shoulders, elbows
    pooled = [np.concatenate(list(group.values()), axis=0)[:, arms] for _, group in rows]
    limits = _square_limits(pooled[0], pad=0.12, exact=pooled[1] if len(pooled) > 1 else None)
    x0, x1, y0, y1 = limits
    edges_x = np.linspace(x0, x1, int(bins) + 1)
    edges_y = np.linspace(y0, y1, int(bins) + 1)
    fractions, means, counts = [], [], []
    for _, group in rows:
        for frames in group.values():
            for j in (left, right):
                h, _, _ = np.histogram2d(frames[:, j, 0], frames[:, j, 1], [edges_x, edges_y])
                fractions.append(h.T / len(frames))  # rows: y bins, columns: x bins
            means.append(frames.mean(axis=0))
            counts.append(len(frames))
    shape = (len(rows), len(generated))
    return HandHistograms(
        rows=tuple(label for label, _ in rows),
        names=tuple(generated),
        limits=limits,
        edges_x=edges_x,
        edges_y=edges_y,
        fractions=np.stack(fractions).reshape(*shape, 2, int(bins), int(bins)),
        mean_poses=np.stack(means).reshape(*shape, 52, 2),
        frames=np.asarray(counts, dtype=np.int64).reshape(shape),
    )


def hand_heatmap(
    poses_by_name: Mapping[str, Any],
    out_path: str | Path,
    *,
    truth_by_name: Mapping[str, Any] | None = None,
    bins: int = 48,
    joint: str = "wrist",
    title: str | None = None,
) -> Path:
    """ "Visual histograms": 2D histograms of where each hand goes, one column per speaker.

    Each panel overlays the histogram of the left (red) and right (blue) wrist positions over
    all frames, as a fraction of the frames, on the panel's mean pose (neck, shoulders, elbows
    and wrists averaged over its frames) drawn as a grey outline; the legend under the panels
    names all three. With ``truth_by_name`` a second row shows the truth of the same speakers;
    its panels contain every true position (generated positions beyond them are counted off
    the panel, and the panel says what share). All panels share the axes and the color scale
    (square-root), so they can be compared. The numbers come from :func:`hand_histograms`;
    this function only draws them. Every label, title and legend entry lies inside the image,
    however few the columns.

    Args:
        poses_by_name: ``{speaker: poses}``, each ``(..., 52, 2)`` PATS-normalized poses (all
            frames pooled); one column per entry, in dict order.
        out_path: image file to write, usually ``.png`` (any format matplotlib saves).
        truth_by_name: optional ``{speaker: true poses}`` with the same keys; default ``None``.
        bins: histogram bins per axis; default 48.
        joint: ``"wrist"`` (joints 6 and 3, default) or ``"hand_root"`` (joints 10 and 31).
        title: optional figure title; default ``None``.

    Returns:
        The path written.

    Raises:
        PoseError: on bad shapes or NaNs.
        ConfigError: on unknown ``joint``, ``bins < 2`` or ``truth_by_name`` with other keys.
        RenderDependencyError: when matplotlib is missing.
    """
    hists = hand_histograms(poses_by_name, truth_by_name=truth_by_name, bins=bins, joint=joint)
    path = _output_path(out_path)
    _draw_hand_heatmap(hists, path, label="wrist" if joint == "wrist" else "hand root", title=title)
    return path


_PANEL_PX = 260  # side of one heat-map panel's cell
_LEFT_PX = 34  # room for the rotated row labels ("generated", "truth")
_RIGHT_PX = 10
_MEAN_POSE = "#bbbbbb"


def _draw_hand_heatmap(hists: HandHistograms, path: Path, *, label: str, title: str | None) -> None:
    """Draw :func:`hand_histograms`' panels on a mean skeleton each and save the figure."""
    _hand_heatmap_figure(hists, label=label, title=title).savefig(path)


def _hand_heatmap_figure(hists: HandHistograms, *, label: str, title: str | None) -> Any:
    """The heat-map Figure, laid out in pixels so its texts fit inside even with one column."""
    _require_matplotlib()
    from matplotlib.colors import PowerNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    x0, x1, y0, y1 = hists.limits
    norm = PowerNorm(gamma=0.5, vmin=0.0, vmax=hists.vmax)
    pairs, _, _ = _bones()
    body_pairs = [(p, c) for p, c in pairs if c <= 6]

    rows, names = hists.rows, hists.names
    width = _LEFT_PX + _PANEL_PX * len(names) + _RIGHT_PX
    fig = _new_figure(width, _PANEL_PX * len(rows))  # the height is set once the texts are laid
    axes = fig.subplots(len(rows), len(names), squeeze=False)
    for r, row_label in enumerate(rows):
        for c, name in enumerate(names):
            ax = axes[r][c]
            _style_pose_axes(ax, hists.limits)
            mean = hists.mean_poses[r, c]
            for p, q in body_pairs:
                ax.plot(mean[[p, q], 0], mean[[p, q], 1], color=_MEAN_POSE, lw=2, zorder=1)
            for h, cmap in zip(hists.fractions[r, c], ("Reds", "Blues"), strict=True):
                ax.pcolormesh(
                    hists.edges_x,
                    hists.edges_y,
                    np.ma.masked_equal(h, 0.0),
                    cmap=cmap,
                    norm=norm,
                    alpha=0.85,
                    zorder=2,
                    shading="flat",
                )
            ax.set_ylim(y1, y0)
            if r == 0:
                ax.set_title(name, fontsize=10)
            if c == 0:
                ax.set_ylabel(row_label, fontsize=10)
            note = f"{hists.frames[r, c]} frames"
            off = 1.0 - float(hists.fractions[r, c].sum(axis=(-1, -2)).min())
            if off >= 0.0005:  # generated positions beyond the box are not drawn: say so
                note += f", {off:.1%} off the panel"
            ax.text(
                0.02,
                0.02,
                note,
                transform=ax.transAxes,
                fontsize=7,
                color="#777777",
                va="bottom",
            )
    handles = [
        Patch(color=_LEFT, label=f"left {label}"),
        Patch(color=_RIGHT, label=f"right {label}"),
        Line2D([], [], color=_MEAN_POSE, lw=2, label="mean pose (shoulders, arms)"),
    ]
    renderer = fig.canvas.get_renderer()
    for ncol in (3, 2, 1):  # as many legend columns as the width holds
        legend = fig.legend(
            handles=handles, loc="lower center", ncol=ncol, frameon=False, fontsize=9
        )
        if ncol == 1 or legend.get_window_extent(renderer).width <= width - 8:
            break
        legend.remove()
    bottom_px = legend.get_window_extent(renderer).height + 6
    top_px = 24.0  # the speakers' names above the first row
    heading = None
    if title:
        heading = fig.suptitle(_wrap_to_width(fig, title, 11, width - 16), fontsize=11, va="top")
        top_px += heading.get_window_extent(renderer).height + 8
    height = top_px + _PANEL_PX * len(rows) + bottom_px
    fig.set_size_inches(width / fig.dpi, height / fig.dpi)
    if heading is not None:
        heading.set_y(1.0 - 6 / height)
    fig.subplots_adjust(
        left=_LEFT_PX / width,
        right=1.0 - _RIGHT_PX / width,
        bottom=bottom_px / height,
        top=1.0 - top_px / height,
        wspace=0.05,
        hspace=0.08,
    )
    return fig


def _wrap_to_width(fig: Any, text: str, fontsize: float, max_px: float) -> str:
    """``text`` broken into lines no wider than ``max_px`` pixels at ``fontsize`` (measured)."""
    import textwrap

    renderer = fig.canvas.get_renderer()
    probe = fig.text(0, 0, text, fontsize=fontsize)
    try:
        chars = len(text)
        while chars > 8 and probe.get_window_extent(renderer).width > max_px:
            chars = max(8, int(chars * 0.9))
            probe.set_text(textwrap.fill(text, chars))
        return probe.get_text()
    finally:
        probe.remove()


def speed_histogram(
    generated: Mapping[str, Any],
    real: Mapping[str, Any] | Any,
    out_path: str | Path,
    *,
    bins: int = 40,
    fps: float = FPS,
    title: str | None = None,
) -> Path:
    """Distributions of per-frame average joint speed, generated versus real, one panel per key.

    Speeds are :func:`personalize.metrics.speed` (pose units per second at ``fps``); each panel
    shows both densities and their Wasserstein-1 distance (:func:`personalize.metrics.w1_speed`).

    Args:
        generated: ``{speaker or strategy: poses}``, each ``(T, 52, 2)`` or ``(N, T, 52, 2)``.
        real: ``{same keys: real poses}``, or one real array shared by every panel.
        out_path: image file to write, usually ``.png``.
        bins: histogram bins; default 40.
        fps: frame rate of the poses; default 15.
        title: optional figure title; default ``None``.

    Returns:
        The path written.

    Raises:
        PoseError: on bad shapes, NaNs or fewer than 2 frames.
        ConfigError: when ``real`` lacks a key of ``generated``, or ``bins < 1``.
        RenderDependencyError: when matplotlib is missing.
    """
    from personalize import metrics

    if not isinstance(generated, Mapping) or not generated:
        raise PoseError(f"generated must be a non-empty dict of name → poses, got {generated!r}")
    if isinstance(real, Mapping):
        missing = [name for name in generated if name not in real]
        if missing:
            raise ConfigError(
                f"real has no poses for {missing}; it has {sorted(real)}. Pass the same keys as "
                "generated, or one real array for every panel"
            )
        real_of = {name: real[name] for name in generated}
    else:
        real_of = {name: real for name in generated}
    if int(bins) < 1:
        raise ConfigError(f"bins must be at least 1, got {bins}")
    speeds = {}
    for name in generated:
        try:
            speeds[name] = (
                metrics.speed(generated[name], fps).ravel(),
                metrics.speed(real_of[name], fps).ravel(),
            )
        except PoseError as err:
            raise PoseError(f"speed_histogram panel {name!r}: {err}") from None
    path = _output_path(out_path)
    _require_matplotlib()
    from scipy.stats import wasserstein_distance

    top = max(float(np.percentile(np.concatenate(pair), 99.5)) for pair in speeds.values())
    edges = np.linspace(0.0, max(top, 1e-6), int(bins) + 1)
    cols = min(len(speeds), 4)
    nrows = -(-len(speeds) // cols)
    fig = _new_figure(300 * cols, 240 * nrows + (30 if title else 0))
    axes = fig.subplots(nrows, cols, squeeze=False)
    for k, (name, (gen, ref)) in enumerate(speeds.items()):
        ax = axes[k // cols][k % cols]
        ax.hist(ref, bins=edges, density=True, color="#888888", alpha=0.45, label="real")
        ax.hist(
            gen, bins=edges, density=True, histtype="step", lw=1.8, color=_RIGHT, label="generated"
        )
        w1 = wasserstein_distance(gen, ref)
        ax.set_title(f"{name}  (W1 = {w1:.1f})", fontsize=10)
        ax.set_xlabel("mean joint speed (pose units / s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_yticks([])
        if k == 0:
            ax.legend(fontsize=8, frameon=False)
    for k in range(len(speeds), nrows * cols):
        axes[k // cols][k % cols].set_visible(False)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path)
    return path


def forgetting_plot(
    curves: Mapping[str, Any],
    out_path: str | Path,
    *,
    experiences: Sequence[str] | None = None,
    title: str | None = None,
    ylabel: str = "(1 − forgetting) %",
) -> Path:
    """Line plot of per-speaker curves across experiences, e.g. ``(1 - forgetting)`` %.

    Meant for the columns of :func:`personalize.metrics.forgetting_curve`: ``curves[name][i]``
    is the value after experience ``i``; NaN (not learned yet) leaves a gap. A dashed line
    marks 100 %.

    Args:
        curves: ``{speaker: (E,) values}``, one line per entry.
        out_path: image file to write, usually ``.png``.
        experiences: optional ``E`` tick labels for the experiences (e.g. speaker names in the
            order they were learned); default ``0 .. E-1``.
        title: optional plot title; default ``None``.
        ylabel: y-axis label; default ``"(1 − forgetting) %"``.

    Returns:
        The path written.

    Raises:
        ConfigError: on an empty dict, non-1-D curves, or a tick list of the wrong length.
        RenderDependencyError: when matplotlib is missing.
    """
    if not isinstance(curves, Mapping) or not curves:
        raise ConfigError(f"curves must be a non-empty dict of name → values, got {curves!r}")
    lines = {}
    for name, values in curves.items():
        arr = np.asarray(values, dtype=np.float64)
        if arr.ndim != 1 or arr.size == 0:
            raise ConfigError(f"curve {name!r} has shape {arr.shape}; expected (E,) values")
        lines[str(name)] = arr
    length = max(len(arr) for arr in lines.values())
    if experiences is not None and len(experiences) != length:
        raise ConfigError(
            f"experiences has {len(experiences)} labels but the longest curve has {length} points"
        )
    path = _output_path(out_path)
    _require_matplotlib()

    fig = _new_figure(max(420, 90 * length + 200), 340)
    ax = fig.add_subplot()
    ax.axhline(100.0, color="#aaaaaa", lw=1, ls="--", zorder=0)
    for name, arr in lines.items():
        ax.plot(np.arange(len(arr)), arr, marker="o", ms=4, lw=1.6, label=name)
    ax.set_xticks(np.arange(length))
    if experiences is not None:
        ax.set_xticklabels([str(e) for e in experiences], rotation=20, ha="right", fontsize=8)
    ax.set_xlabel("experience", fontsize=9)
    ax.set_ylabel(ylabel, fontsize=9)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.25)
    ax.legend(fontsize=8, frameon=False, loc="best")
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    return path
