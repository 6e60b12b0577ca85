"""Video in, gestures out: ``extract``, and the helpers ``add-speaker --video``,
``generate --format`` and ``render --over-video`` call (issue 12).

The functions are not registered here; :mod:`personalize.cli` does that::

    app.command()(extract)

Every video is read and checked before anything is written, so a bad file among several
leaves ``--out`` as it was.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from pathlib import Path
from typing import Annotated, Any

import typer

from personalize.cli.options import DATA, OUTPUT, json_flag
from personalize.cli.output import err, out, print_json
from personalize.errors import ConfigError, DataError

VideoFiles = Annotated[
    list[Path],
    typer.Argument(
        metavar="VIDEO...", help="Video files of one speaker talking, each with its audio track."
    ),
]

MaxGap = Annotated[
    float,
    typer.Option(
        help="Longest stretch (seconds) without the speaker's body that is filled by "
        "interpolation; a longer one is an error naming it.",
        min=0.0,
        rich_help_panel=DATA,
    ),
]


def _progress(label: str, enabled: bool) -> tuple[AbstractContextManager, Any]:
    """Progress of one video and the ``progress(done, total)`` callback that moves it.

    On a terminal, a transient rich bar on stderr; otherwise (a log file, CI) plain lines on
    stderr, one per interval (:class:`personalize.progress.PlainProgress`: frames done of
    expected, elapsed, time left; 30 s or ``$PERSONALIZE_PROGRESS_INTERVAL``), so a long
    extraction is never silent. Disabled: a do-nothing context and no callback.
    """
    if not enabled:
        return nullcontext(), None
    if not err.is_terminal:
        from personalize.progress import PlainProgress  # imports torch: only when needed

        lines = PlainProgress(label, unit="frame")

        @contextmanager
        def plain() -> Iterator[None]:
            lines.restart()
            yield
            lines.finish()

        return plain(), lambda done, total: lines.update(done, max(total, done))

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   console=err, transient=True)  # fmt: skip
    task = bar.add_task(label, total=None)

    def update(done: int, total: int) -> None:
        bar.update(task, completed=done, total=max(total, done))

    return bar, update


Landmarker = Annotated[
    str,
    typer.Option(
        help="holistic: body and hands; pose: the body alone, about twice as fast (hands "
        "follow the wrists, no finger motion).",
        rich_help_panel=DATA,
    ),
]


def extract_videos(
    videos: list[Path],
    *,
    max_gap: float = 0.5,
    landmarker: str = "holistic",
    show_progress: bool = True,
) -> list[Any]:
    """Extract every video (nothing written); the first bad one raises its error.

    Returns:
        one :class:`~personalize.data.video.VideoExtraction` per video, in order.
    """
    from personalize.data.video import extract_video

    if not videos:
        raise ConfigError("give at least one video file")
    stems = [v.stem for v in videos]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise ConfigError(f"several videos are named {', '.join(dupes)}; clip names must differ")
    results = []
    for video in videos:
        shown, update = _progress(f"extracting {video.name}", show_progress)
        with shown:
            results.append(
                extract_video(video, max_gap_s=max_gap, landmarker=landmarker, progress=update)
            )
    return results


def extract(
    videos: VideoFiles,
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Folder to write <video>.wav + <video>.npz into (the speaker-folder format "
            "--data reads).",
            rich_help_panel=OUTPUT,
        ),
    ],
    max_gap: MaxGap = 0.5,
    landmarker: Landmarker = "holistic",
    overwrite: Annotated[
        bool,
        typer.Option(help="Replace clips of the same name in --out.", rich_help_panel=OUTPUT),
    ] = False,
    as_json: Annotated[bool, json_flag("the quality reports")] = False,
) -> None:
    """Extract a speaker's poses and speech from videos (MediaPipe Holistic, no OpenPose).

    Writes one clip pair per video and prints a quality report: frames with a body and with
    each hand, the longest gap, the mean confidence. Needs `pip install "personalize[video]"`.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError(f"--out {str(out_dir)!r} exists and is not a folder")
    if not overwrite:
        taken = [v.stem for v in videos if (out_dir / f"{v.stem}.npz").exists()
                 or (out_dir / f"{v.stem}.wav").exists()]  # fmt: skip
        if taken:
            raise DataError(
                f"{str(out_dir)!r} already holds clip(s) {', '.join(taken)}; pass --overwrite "
                "to replace them"
            )
    extractions = extract_videos(
        videos, max_gap=max_gap, landmarker=landmarker, show_progress=not as_json
    )
    written = []
    for extraction in extractions:
        wav, npz = extraction.save(out_dir)
        written.append({"wav": str(wav), "npz": str(npz), **extraction.quality.model_dump()})
    if as_json:
        print_json({"out": str(out_dir), "clips": written})
        return
    for extraction in extractions:
        out.print(extraction.quality.summary(), markup=False)
    out.print(
        f"wrote {len(extractions)} clip(s) to {out_dir}; learn them with: personalize "
        f"add-speaker AGENT_DIR NAME --data {out_dir}",
        markup=False,
    )


def video_experience(
    videos: list[Path],
    name: str,
    *,
    max_gap: float = 0.5,
    landmarker: str = "holistic",
    quiet: bool = False,
) -> tuple[Any, list[dict[str, Any]]]:
    """The :class:`~personalize.data.Experience` and quality reports of ``add-speaker --video``.

    Prints each quality report on stderr unless ``quiet``; returns
    ``(experience, [quality.model_dump() per video])`` for the registry entry.
    """
    from personalize.data.experience import Experience

    extractions = extract_videos(
        videos, max_gap=max_gap, landmarker=landmarker, show_progress=not quiet
    )
    if not quiet:
        for extraction in extractions:
            err.print(extraction.quality.summary(), markup=False)
    experience = Experience(
        name, tuple(e.clip() for e in extractions), source=", ".join(str(v) for v in videos)
    )
    return experience, [e.quality.model_dump() for e in extractions]


def write_generated(
    poses: Any,
    out_path: Path,
    fmt: str,
    *,
    speaker: str | None = None,
    canvas: tuple[int, int] = (512, 512),
) -> Path:
    """What ``generate --format npz|openpose-json|pose-images --canvas WxH`` writes."""
    from personalize.export import write_poses

    return write_poses(poses, out_path, fmt, speaker=speaker, canvas=canvas)


def parse_canvas(value: str) -> tuple[int, int]:
    """``"512x512"`` → ``(512, 512)`` (the ``--canvas`` option)."""
    try:
        w, h = (int(v) for v in value.lower().split("x"))
    except ValueError:
        raise ConfigError(
            f"--canvas must be WIDTHxHEIGHT in pixels, e.g. 512x512; got {value!r}"
        ) from None
    return w, h


def render_over(poses_file: Path, video: Path, out_file: Path, *, size: int | None = 640) -> None:
    """What ``render POSES OUT --over-video VIDEO`` does: the skeleton over the video's frames."""
    from personalize.render_video import render_over_video

    render_over_video(poses_file, video, out_file, max_side=size, overwrite=True)
    out.print(f"wrote {out_file}: {poses_file.name} drawn over {video.name}", markup=False)
