"""Figures of the synthetic corpus for docs/data.md (SPEC 2.6).

Draws, for the default corpus of a seed:

- ``lag_correlation.png``: correlation of wrist speed with the audio energy envelope as a
  function of lag, per speaker; each peaks near the speaker's own lag (gestures follow audio);
- ``hand_heatmaps.png``: where each speaker's wrists go (speakers differ);
- ``strokes.png``: every speaker's rest pose and stroke vocabulary;
- ``same_audio.png``: one stretch of speech (log-mel spectrogram, stressed syllables) and the
  wrist height two speakers produce for it (same audio, different gestures).

Run: ``.venv/bin/python examples/corpus_figures.py --out docs/figures``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from personalize import synthetic  # noqa: E402
from personalize.data.poses import FPS, LWRIST, PARENTS, RWRIST, neck_relative  # noqa: E402

MAX_LAG_FRAMES = 10


def gesturing_wrists(style: synthetic.SpeakerStyle) -> list[int]:
    """Joint indices of the wrist(s) a speaker gestures with."""
    return {"right": [RWRIST], "left": [LWRIST], "both": [RWRIST, LWRIST]}[style.dominant_arm]


def lag_curve(speaker: synthetic.SpeakerData) -> tuple[np.ndarray, np.ndarray]:
    """Correlation of wrist speed at t with energy at t - lag, for lags of +-10 frames."""
    wrists = gesturing_wrists(speaker.style)
    speeds, energies = [], []
    for clip in speaker.train.clips:
        pose = clip.poses[:, wrists]
        speeds.append(np.linalg.norm(pose[2:] - pose[:-2], axis=-1).mean(-1) / 2)
        energies.append(synthetic.energy_envelope(clip.audio, clip.num_frames)[1:-1])
    lags = np.arange(-MAX_LAG_FRAMES, MAX_LAG_FRAMES + 1)
    corr = []
    for lag in lags:
        a, b = [], []
        for v, e in zip(speeds, energies, strict=True):
            a.append(v[lag:] if lag >= 0 else v[:lag])
            b.append(e[: len(e) - lag] if lag >= 0 else e[-lag:])
        corr.append(np.corrcoef(np.concatenate(a), np.concatenate(b))[0, 1])
    return lags / FPS, np.asarray(corr)


def save(fig: plt.Figure, path: Path, dpi: int) -> Path:
    """Save a figure as a small PNG (palette of 128 colours) and close it."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    buf.seek(0)
    image = Image.open(buf).convert("RGB").quantize(colors=128)
    image.save(path, optimize=True)
    return path


def draw_skeleton(ax: plt.Axes, pose: np.ndarray, **kwargs) -> None:
    """Draw one neck-relative (52, 2) pose as bones."""
    for j, parent in enumerate(PARENTS):
        if parent >= 0:
            ax.plot(pose[[j, parent], 0], pose[[j, parent], 1], **kwargs)


def fig_lag_correlation(corpus: synthetic.Corpus, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for spk, color in zip(corpus.speakers, colors, strict=False):
        lags, corr = lag_curve(spk)
        peak = lags[np.argmax(corr)]
        label = f"{spk.name}: lag {spk.style.lag_s:+.2f} s, peak {peak:+.2f} s"
        ax.plot(lags, corr, color=color, lw=2, label=label)
        ax.axvline(spk.style.lag_s, color=color, ls="--", lw=1)
    ax.axhline(0, color="0.6", lw=0.8)
    ax.set_xlabel("lag of wrist speed behind audio energy (s)")
    ax.set_ylabel("Pearson correlation")
    ax.set_title("Gestures follow the audio (dashed: each speaker's style lag)")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return save(fig, out / "lag_correlation.png", dpi=80)


def fig_hand_heatmaps(corpus: synthetic.Corpus, out: Path) -> Path:
    speakers = corpus.speakers
    fig, axes = plt.subplots(1, len(speakers), figsize=(2.6 * len(speakers), 3.2))
    bins = [np.linspace(-520, 520, 66), np.linspace(-250, 650, 57)]
    for ax, spk in zip(axes, speakers, strict=True):
        poses = neck_relative(spk.train.all_poses())
        wrists = poses[:, [RWRIST, LWRIST]].reshape(-1, 2)
        hist, _, _ = np.histogram2d(wrists[:, 0], wrists[:, 1], bins=bins)
        ax.imshow(
            np.log1p(hist.T), extent=(bins[0][0], bins[0][-1], bins[1][-1], bins[1][0]),
            cmap="magma", aspect="equal",
        )  # fmt: skip
        draw_skeleton(ax, np.median(poses, axis=0), color="w", lw=0.8, alpha=0.7)
        s = spk.style
        ax.set_title(f"{spk.name}\n{s.dominant_arm} arm, yaw {s.orientation_deg:+.0f}°", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Where the wrists go (log counts, neck-relative; white: median pose)", fontsize=10)
    fig.tight_layout()
    return save(fig, out / "hand_heatmaps.png", dpi=80)


def fig_strokes(corpus: synthetic.Corpus, out: Path) -> Path:
    speakers = corpus.speakers
    cols = 1 + max(len(s.style.strokes) for s in speakers)
    fig, axes = plt.subplots(len(speakers), cols, figsize=(1.5 * cols, 1.6 * len(speakers)))
    for row, spk in zip(axes, speakers, strict=True):
        s = spk.style
        arms = [(s.rest_right, s.rest_left, s.rest_curl, s.rest_curl, "rest")]
        for k, st in enumerate(s.strokes):
            right = np.add(s.rest_right, np.multiply(st.right, s.extent))
            left = np.add(s.rest_left, np.multiply(st.left, s.extent))
            rc, lc = synthetic.HAND_SHAPES[st.right_hand], synthetic.HAND_SHAPES[st.left_hand]
            arms.append((right, left, rc, lc, f"stroke {k}"))
        for ax, (right, left, rc, lc, title) in zip(row, arms, strict=False):
            curl_r = np.broadcast_to(rc, (1, 5))
            curl_l = np.broadcast_to(lc, (1, 5))
            pose = synthetic.skeleton(
                np.array([right]), np.array([left]), curl_r, curl_l,
                roll_deg=s.tilt_deg, yaw_deg=s.orientation_deg,
            )  # fmt: skip
            draw_skeleton(ax, neck_relative(pose)[0], color="k", lw=1)
            ax.set_title(title, fontsize=7)
        row[0].set_ylabel(spk.name, fontsize=8)
        for ax in row:
            ax.set_xlim(-480, 480)
            ax.set_ylim(620, -260)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if not ax.lines:
                ax.axis("off")
    fig.suptitle("Rest pose and stroke vocabulary of each speaker", fontsize=10)
    fig.tight_layout()
    return save(fig, out / "strokes.png", dpi=80)


def fig_same_audio(corpus: synthetic.Corpus, out: Path, seconds: float = 10.0) -> Path:
    owner = corpus.targets[0]
    other = corpus.targets[1]
    clip = owner.synthesize("test", 0)
    events = clip.events
    n = round(seconds * FPS)
    t = np.arange(n) / FPS
    fig, axes = plt.subplots(3, 1, figsize=(8.5, 5.8), sharex=True,
                             gridspec_kw={"height_ratios": [2, 1, 2]})  # fmt: skip
    feats = clip.features[: round(seconds * 100)]
    axes[0].imshow(feats.T, origin="lower", aspect="auto", extent=(0, seconds, 0, 64),
                   cmap="viridis")  # fmt: skip
    stressed = events.nucleus_center[events.stressed]
    for x in stressed[stressed < seconds]:
        axes[0].axvline(x, color="w", ls=":", lw=1)
    axes[0].set_ylabel("mel band")
    axes[0].set_title(f"{owner.name}'s speech: log_mel_400 (dotted: stressed syllables)")
    energy = synthetic.energy_envelope(clip.features, len(clip.poses))[:n]
    axes[1].plot(t, energy, color="k")
    axes[1].set_ylabel("energy")
    for spk, color in ((owner, "C0"), (other, "C3")):
        poses = neck_relative(synthetic.animate(spk.style, events, len(clip.poses), seed=1))[:n]
        plan = synthetic.plan_strokes(spk.style, events)
        for w, ls in zip(gesturing_wrists(spk.style), ("-", "--"), strict=False):
            name = "right" if w == RWRIST else "left"
            axes[2].plot(t, -poses[:, w, 1], color=color, ls=ls,
                         label=f"{spk.name} {name} wrist")  # fmt: skip
        for x, k in zip(plan.time, plan.stroke, strict=True):
            if x < seconds:
                axes[2].annotate(str(k), (x, 1.0), xycoords=("data", "axes fraction"),
                                 color=color, fontsize=8, ha="center", va="top")  # fmt: skip
    axes[2].set_ylabel("wrist height (up = +)")
    axes[2].set_xlabel("time (s)")
    axes[2].set_title("Same audio, two speakers' gestures (numbers: stroke fired)", fontsize=10)
    axes[2].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return save(fig, out / "same_audio.png", dpi=72)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="corpus seed")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    corpus = synthetic.make_corpus(seed=args.seed)
    for draw in (fig_lag_correlation, fig_hand_heatmaps, fig_strokes, fig_same_audio):
        print(draw(corpus, args.out))


if __name__ == "__main__":
    main()
