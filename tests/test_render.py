"""personalize.render writes the files it promises, and fails clearly (SPEC 7 plots)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import personalize
from personalize import render
from personalize.errors import ConfigError, PoseError

pytest.importorskip("matplotlib")
Image = pytest.importorskip("PIL.Image")

GIF_MAGIC = (b"GIF87a", b"GIF89a")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _clip(frames: int = 8, seed: int = 0) -> np.ndarray:
    """A moving skeleton in PATS units, with an absolute neck position."""
    rng = np.random.default_rng(seed)
    base = rng.normal(0.0, 80.0, size=(52, 2))
    drift = np.cumsum(rng.normal(0.0, 5.0, size=(frames, 52, 2)), axis=0)
    poses = base + drift
    poses[:, 0] = (640.0, 360.0)
    return poses


def _frames_and_size(path: Path) -> tuple[int, tuple[int, int]]:
    with Image.open(path) as image:
        return image.n_frames, image.size


# ----------------------------------------------------------------------------- import


def test_import_does_not_load_matplotlib() -> None:
    root = Path(personalize.__file__).resolve().parents[1]
    code = (
        "import sys, personalize.render, personalize.metrics; "
        "print(sorted(m for m in ('matplotlib', 'imageio', 'PIL') if m in sys.modules))"
    )
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
    }
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.strip() == "[]"


def test_missing_matplotlib_says_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(render.RenderDependencyError, match=r"personalize\[render\]"):
        render.render_animation(_clip(), tmp_path / "a.gif")
    with pytest.raises(ImportError):  # RenderDependencyError is an ImportError
        render.forgetting_plot({"a": [100.0, 90.0]}, tmp_path / "f.png")


# ----------------------------------------------------------------------------- animation


def test_gif_has_one_frame_per_pose_frame(tmp_path: Path) -> None:
    out = render.render_animation(_clip(8), tmp_path / "clip.gif", title="oliver", size=96)
    assert out == tmp_path / "clip.gif"
    assert out.read_bytes()[:6] in GIF_MAGIC
    frames, (width, height) = _frames_and_size(out)
    assert frames == 8
    assert width == 96


def test_gif_of_a_still_pose_keeps_every_frame(tmp_path: Path) -> None:
    still = np.repeat(_clip(1), 5, axis=0)
    out = render.render_animation(still, tmp_path / "still.gif", size=64)
    assert _frames_and_size(out)[0] == 5  # the clock text makes every frame distinct


def test_side_by_side_with_truth(tmp_path: Path) -> None:
    out = render.render_animation(
        _clip(6, seed=1), tmp_path / "pair.gif", truth=_clip(6, seed=2), size=96
    )
    frames, (width, _) = _frames_and_size(out)
    assert frames == 6
    assert width == 2 * 96


def test_torch_and_flat_layout_accepted(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from personalize.data.poses import as_flat

    out = render.render_animation(torch.tensor(_clip(3)), tmp_path / "t.gif", size=64)
    assert _frames_and_size(out)[0] == 3
    out = render.render_animation(as_flat(_clip(3)), tmp_path / "f.gif", size=64)
    assert _frames_and_size(out)[0] == 3


def test_animation_bad_input_raises(tmp_path: Path) -> None:
    with pytest.raises(PoseError):
        render.render_animation(np.zeros((4, 51, 2)), tmp_path / "a.gif")
    with pytest.raises(PoseError, match="one clip"):
        render.render_animation(np.zeros((2, 4, 52, 2)), tmp_path / "a.gif")
    with pytest.raises(PoseError, match="same length"):
        render.render_animation(_clip(4), tmp_path / "a.gif", truth=_clip(5))
    nan = _clip(4)
    nan[1, 3, 0] = np.nan
    with pytest.raises(PoseError, match="NaN"):
        render.render_animation(nan, tmp_path / "a.gif")
    with pytest.raises(PoseError, match="empty"):
        render.render_animation(np.zeros((0, 52, 2)), tmp_path / "a.gif")
    with pytest.raises(ConfigError, match=".gif"):
        render.render_animation(_clip(4), tmp_path / "a.avi")
    with pytest.raises(ConfigError):
        render.render_animation(_clip(4), tmp_path / "a.gif", fps=0)
    assert not list(tmp_path.iterdir())


def test_mp4_needs_an_encoder_or_writes_one(tmp_path: Path) -> None:
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        with pytest.raises(render.RenderDependencyError, match=r"\.gif"):
            render.render_animation(_clip(4), tmp_path / "a.mp4", size=64)
        return
    out = render.render_animation(_clip(4), tmp_path / "a.mp4", size=64)
    assert out.read_bytes()[4:8] == b"ftyp"


# ----------------------------------------------------------------------------- plots


def test_hand_heatmap_png(tmp_path: Path) -> None:
    generated = {"oliver": _clip(20, seed=1), "maher": _clip(20, seed=2)[None]}
    truth = {"maher": _clip(30, seed=3), "oliver": _clip(30, seed=4)}
    out = render.hand_heatmap(generated, tmp_path / "hands.png", truth_by_name=truth, bins=16)
    assert out.read_bytes()[:8] == PNG_MAGIC
    single = render.hand_heatmap(
        {"oliver": _clip(20)}, tmp_path / "sub" / "one.png", joint="hand_root"
    )
    assert single.read_bytes()[:8] == PNG_MAGIC
    with Image.open(out) as two_rows, Image.open(single) as one_row:
        assert two_rows.size[0] > one_row.size[0]
        assert two_rows.size[1] > one_row.size[1]


def test_hand_histograms_are_pure_maths(monkeypatch: pytest.MonkeyPatch) -> None:
    """The numbers behind the heatmap, without matplotlib: a hand held still fills one bin."""

    def no_matplotlib() -> None:
        raise AssertionError("hand_histograms must not need matplotlib")

    monkeypatch.setattr(render, "_require_matplotlib", no_matplotlib)
    still = np.repeat(_clip(1, seed=5), 12, axis=0)  # 12 identical frames
    moving = _clip(20, seed=6)
    hists = render.hand_histograms(
        {"still": still, "moving": moving}, truth_by_name={"moving": moving, "still": still},
        bins=10,
    )  # fmt: skip
    assert hists.rows == ("generated", "truth") and hists.names == ("still", "moving")
    assert hists.fractions.shape == (2, 2, 2, 10, 10)
    assert hists.mean_poses.shape == (2, 2, 52, 2)
    assert hists.frames.tolist() == [[12, 20], [12, 20]]
    np.testing.assert_array_equal(hists.fractions[0], hists.fractions[1])  # truth = generated
    assert hists.edges_x.shape == hists.edges_y.shape == (11,)
    x0, x1, y0, y1 = hists.limits
    assert x1 - x0 == pytest.approx(y1 - y0)  # square panels
    assert (hists.edges_x[0], hists.edges_x[-1]) == (x0, x1)
    # Every frame of the still speaker falls in the one bin holding its wrist: fraction 1.
    rel = still[0]  # PATS joints are neck-relative already; joint 0 holds the neck
    for hand, joint in enumerate((6, 3)):  # left wrist, right wrist
        h = hists.fractions[0, 0, hand]
        assert h.sum() == pytest.approx(1.0) and h.max() == pytest.approx(1.0)
        iy, ix = np.unravel_index(np.argmax(h), h.shape)  # rows are y bins
        assert hists.edges_x[ix] <= rel[joint, 0] <= hists.edges_x[ix + 1]
        assert hists.edges_y[iy] <= rel[joint, 1] <= hists.edges_y[iy + 1]
    np.testing.assert_allclose(hists.mean_poses[0, 1, 1:], moving.mean(0)[1:])
    assert hists.mean_poses[0, 1, 0].tolist() == [0.0, 0.0]  # neck-relative
    assert hists.vmax == 1.0
    assert 0.0 < hists.fractions[0, 1].sum(axis=(-1, -2)).min() <= 1.0  # a share of the frames
    with pytest.raises(ConfigError, match="bins"):
        render.hand_histograms({"a": still}, bins=1)


def test_hand_heatmap_bad_input(tmp_path: Path) -> None:
    with pytest.raises(PoseError):
        render.hand_heatmap({}, tmp_path / "h.png")
    with pytest.raises(PoseError):
        render.hand_heatmap({"a": np.zeros((3, 50, 2))}, tmp_path / "h.png")
    with pytest.raises(ConfigError, match="same speakers"):
        render.hand_heatmap({"a": _clip()}, tmp_path / "h.png", truth_by_name={"b": _clip()})
    with pytest.raises(ConfigError, match="joint"):
        render.hand_heatmap({"a": _clip()}, tmp_path / "h.png", joint="elbow")


def test_speed_histogram_png(tmp_path: Path) -> None:
    generated = {"cdiffgan": _clip(20, seed=1), "replay": _clip(20, seed=2)}
    out = render.speed_histogram(generated, _clip(25, seed=3), tmp_path / "speed.png")
    assert out.read_bytes()[:8] == PNG_MAGIC
    real = {"cdiffgan": _clip(10), "replay": _clip(10)[None]}
    out = render.speed_histogram(generated, real, tmp_path / "speed2.png", title="speeds")
    assert out.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ConfigError, match="replay"):
        render.speed_histogram(generated, {"cdiffgan": _clip()}, tmp_path / "x.png")
    with pytest.raises(PoseError):
        render.speed_histogram({"a": _clip(1)}, _clip(), tmp_path / "x.png")


def test_forgetting_plot_png(tmp_path: Path) -> None:
    curves = {"maher": np.array([np.nan, 100.0, 80.0]), "chemistry": [np.nan, np.nan, 100.0]}
    out = render.forgetting_plot(
        curves, tmp_path / "forget.png", experiences=["oliver", "maher", "chemistry"]
    )
    assert out.read_bytes()[:8] == PNG_MAGIC
    with pytest.raises(ConfigError, match="labels"):
        render.forgetting_plot(curves, tmp_path / "x.png", experiences=["a"])
    with pytest.raises(ConfigError):
        render.forgetting_plot({"a": np.zeros((2, 2))}, tmp_path / "x.png")
    with pytest.raises(ConfigError):
        render.forgetting_plot({}, tmp_path / "x.png")


# ----------------------------------------------------------------------------- heat-map layout


def _long_reach(frames: int = 1000, seed: int = 7) -> np.ndarray:
    """Poses whose left wrist, in 3 frames of ``frames`` (under 0.5 %), reaches far to the left."""
    poses = _clip(frames, seed=seed)
    poses[::400, 6] = (-2500.0, 300.0)  # a percentile box would leave these out
    return poses


def _heatmap_figure(columns: int, title: str | None) -> object:
    """The heat-map figure of ``columns`` speakers with a truth row, drawn on its Agg canvas."""
    names = ["oliver", "maher", "chemistry", "ytch_prof"][:columns]
    generated = {n: _clip(40, seed=k) for k, n in enumerate(names)}
    truth = {n: _long_reach(seed=10 + k) for k, n in enumerate(names)}
    hists = render.hand_histograms(generated, truth_by_name=truth, bins=16)
    fig = render._hand_heatmap_figure(hists, label="wrist", title=title)
    fig.canvas.draw()
    return fig


@pytest.mark.parametrize("columns", [1, 4])
@pytest.mark.parametrize("title", [None, "cdiffgan after experience 4 (ytch_prof), seed 0"])
def test_heatmap_texts_lie_inside_the_image(columns: int, title: str | None) -> None:
    """Row labels, speaker names, title, notes and legend are all drawn within the canvas."""
    from matplotlib.text import Text

    fig = _heatmap_figure(columns, title)
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    texts = [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]
    shown = {t.get_text() for t in texts}
    assert {"generated", "truth", "left wrist", "right wrist"} <= shown
    for text in texts:
        ext = text.get_window_extent(renderer)
        assert ext.x0 >= box.x0 - 0.5 and ext.x1 <= box.x1 + 0.5, text.get_text()
        assert ext.y0 >= box.y0 - 0.5 and ext.y1 <= box.y1 + 0.5, text.get_text()
    axes = fig.axes[0]
    label = axes.yaxis.label
    assert label.get_text() == "generated" and label.get_rotation() == 90


def test_heatmap_legend_names_the_grey_outline() -> None:
    """The grey lines in every panel are the panel's mean pose, and the legend says so."""
    from matplotlib.colors import to_hex

    fig = _heatmap_figure(2, None)
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    entries = dict(zip(labels, legend.legend_handles, strict=True))
    outline = entries["mean pose (shoulders, arms)"]
    for ax in fig.axes:
        colors = {to_hex(line.get_color()) for line in ax.get_lines()}
        assert colors == {to_hex(outline.get_color())}


def test_heatmap_truth_is_never_cut_at_the_panel_edge() -> None:
    """Every true wrist position lies inside the panels, however rare its reach."""
    truth = _long_reach()
    generated = _clip(200, seed=3)
    hists = render.hand_histograms({"oliver": generated}, truth_by_name={"oliver": truth})
    x0, x1, y0, y1 = hists.limits
    for joint in (3, 6):
        assert x0 <= truth[:, joint, 0].min() and truth[:, joint, 0].max() <= x1
        assert y0 <= truth[:, joint, 1].min() and truth[:, joint, 1].max() <= y1
    np.testing.assert_allclose(hists.fractions[1].sum(axis=(-1, -2)), 1.0)  # none dropped


def test_heatmap_says_how_much_generated_motion_is_off_the_panel() -> None:
    """A few wild generated frames do not shrink the panels; the panel reports them instead."""
    wild = _clip(200, seed=3)
    wild[:2, 6] = (9000.0, 9000.0)  # 1 % of the left wrist's positions
    calm = _clip(200, seed=4)
    hists = render.hand_histograms({"oliver": wild}, truth_by_name={"oliver": calm}, bins=16)
    assert hists.limits[1] < 2000.0  # the box follows the bulk, not the two outliers
    assert hists.fractions[0, 0, 0].sum() == pytest.approx(0.99)
    fig = render._hand_heatmap_figure(hists, label="wrist", title=None)
    notes = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert notes == ["200 frames, 1.0% off the panel", "200 frames"]


def test_animation_frame_holds_the_whole_truth() -> None:
    """The animation's box contains every true joint, generated outliers aside."""
    truth = _long_reach(200)
    x0, x1, y0, y1 = render._square_limits(_clip(200, seed=2), exact=truth)
    flat = truth.reshape(-1, 2)
    assert x0 <= flat[:, 0].min() and flat[:, 0].max() <= x1
    assert y0 <= flat[:, 1].min() and flat[:, 1].max() <= y1
