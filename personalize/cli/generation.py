"""Using an agent: generate gestures for speech, render poses, evaluate on held-out data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from personalize.cli.inputs import baseline_data, held_out_data, load_agent, load_data
from personalize.cli.options import (
    DATA,
    OUTPUT,
    AgentDir,
    json_flag,
    match_audio_option,
    match_audio_weight,
)
from personalize.cli.output import note, out, print_json, scores_table, spinner
from personalize.errors import ConfigError, DataError


def generate(
    agent_dir: AgentDir,
    speaker: Annotated[str, typer.Option(help="A speaker the agent knows.")],
    audio: Annotated[Path, typer.Option(help="Speech audio file (.wav, .flac, .mp3, .ogg).")],
    out_file: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Where to write: a .npz (poses (T, 52, 2) float32, fps 15) for --format npz, "
            "else a folder of per-frame files.",
            rich_help_panel=OUTPUT,
        ),
    ],
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            help="npz; openpose-json (OpenPose BODY_25 + hands per frame, in pixels of "
            "--canvas); pose-images (OpenPose-colour skeletons on black, the images "
            "pose-guided video models read).",
            rich_help_panel=OUTPUT,
        ),
    ] = "npz",
    canvas: Annotated[
        str,
        typer.Option(
            help="WIDTHxHEIGHT in pixels of the openpose-json / pose-images canvas.",
            rich_help_panel=OUTPUT,
        ),
    ] = "512x512",
    render_file: Annotated[
        Path | None,
        typer.Option(
            "--render", help="Also render an animation (.gif or .mp4).", rich_help_panel=OUTPUT
        ),
    ] = None,
    match_motion: Annotated[
        Path | None,
        typer.Option(
            "--match-motion",
            metavar="DATA",
            help="Snap the generated motion to the speaker's own recorded motion: the train "
            "split of their folder in this data folder or PATS root (motion matching, "
            "docs/usage.md; the agent keeps no speaker's poses).",
            rich_help_panel=DATA,
        ),
    ] = None,
    match_audio: Annotated[float | None, match_audio_option()] = None,
    as_json: Annotated[bool, json_flag("what was written")] = False,
) -> None:
    """Generate a speaker's gestures for a speech audio file."""
    import numpy as np

    from personalize.cli.video import parse_canvas, write_generated
    from personalize.data.poses import FPS
    from personalize.export import FORMATS

    # Every option is checked before the agent is loaded.
    if fmt not in FORMATS:
        raise ConfigError(f"--format must be one of {', '.join(FORMATS)}; got {fmt!r}")
    if fmt == "npz" and out_file.suffix.lower() != ".npz":
        raise ConfigError(f"--out must end in .npz, got {str(out_file)!r}")
    if fmt != "npz" and out_file.exists() and not out_file.is_dir():
        raise ConfigError(f"--format {fmt} writes a folder; {str(out_file)!r} is a file")
    size = parse_canvas(canvas)
    audio_weight = match_audio_weight(match_audio, match_motion is not None)
    agent = load_agent(agent_dir)
    library = None
    if match_motion is not None:
        from personalize.matching import MotionLibrary

        agent.registry.get(speaker)  # an unknown speaker fails before the data is read
        train = load_data(match_motion, speaker, "train")
        library = MotionLibrary.from_experience(train, audio_weight=audio_weight)
    with spinner("generating", not as_json):  # checks the speaker, then reads the audio
        poses = agent.generate(audio, speaker=speaker, motion_library=library)
        poses = poses.astype(np.float32)
    write_generated(poses, out_file, fmt, speaker=speaker, canvas=size)
    matching = None if library is None else library.summary()
    result = {
        "out": str(out_file),
        "format": fmt,
        "frames": int(len(poses)),
        "seconds": len(poses) / FPS,
        "fps": FPS,
        "speaker": speaker,
        "motion_matching": matching,
    }
    if render_file is not None:
        from personalize.render import render_animation

        with spinner(f"rendering {render_file}", not as_json):
            render_animation(poses, render_file, title=f"{speaker} — {audio.name}")
        result["render"] = str(render_file)
    if as_json:
        print_json(result)
        return
    out.print(
        f"wrote {out_file}: {len(poses)} frames ({len(poses) / FPS:.1f} s at {FPS} fps) "
        f"for {speaker!r}",
        markup=False,
    )
    if render_file is not None:
        out.print(f"rendered {render_file}", markup=False)


def render(
    poses_file: Annotated[
        Path, typer.Argument(metavar="POSES", help="Poses: .npz (key poses) or .npy.")
    ],
    out_file: Annotated[
        Path, typer.Argument(metavar="OUT", help="Animation to write: .gif or .mp4.")
    ],
    truth: Annotated[
        Path | None, typer.Option(help="True poses to draw alongside (.npz or .npy).")
    ] = None,
    title: Annotated[str | None, typer.Option(help="Text above the animation.")] = None,
    size: Annotated[int, typer.Option(help="Side of each panel in pixels.", min=64)] = 320,
    over_video: Annotated[
        Path | None,
        typer.Option(
            help="Draw the poses over this video's frames instead (check a `personalize "
            "extract`); OUT is .mp4, .gif or a folder of PNG frames.",
        ),
    ] = None,
) -> None:
    """Render poses as a skeleton animation, optionally next to the truth or over a video."""
    from personalize.data.poses import FPS
    from personalize.data.speaker_dir import load_poses_file
    from personalize.render import render_animation

    if over_video is not None:
        if truth is not None:
            raise ConfigError("--over-video draws one skeleton; leave out --truth")
        from personalize.cli.video import render_over

        render_over(poses_file, over_video, out_file, size=max(size, 640))
        return
    poses = load_poses_file(poses_file)
    real = load_poses_file(truth) if truth is not None else None
    if real is not None and len(real) != len(poses):
        n = min(len(real), len(poses))
        note(f"poses have {len(poses)} frames and the truth {len(real)}; rendering the first {n}")
        poses, real = poses[:n], real[:n]
    with spinner(f"rendering {len(poses)} frames"):
        render_animation(poses, out_file, truth=real, title=title, size=size)
    out.print(f"wrote {out_file}: {len(poses)} frames ({len(poses) / FPS:.1f} s)", markup=False)


def evaluate(
    agent_dir: AgentDir,
    data: Annotated[
        Path,
        typer.Option(
            help="A data folder (SPEAKER/test), a PATS root, or with --speaker "
            "a folder of clip pairs.",
            rich_help_panel=DATA,
        ),
    ],
    speaker: Annotated[
        str | None,
        typer.Option(
            help="Evaluate only this speaker (default: every known speaker "
            "with test data in --data).",
            rich_help_panel=DATA,
        ),
    ] = None,
    baselines: Annotated[
        bool,
        typer.Option(
            "--baselines/--no-baselines",
            help="Also score the median, retrieval and source baselines of each speaker; they "
            "need its train split in --data (SPEAKER/train, or a PATS root).",
            rich_help_panel=OUTPUT,
        ),
    ] = True,
    match_motion: Annotated[
        bool,
        typer.Option(
            "--match-motion",
            help="Score each speaker's poses after motion matching against its train split "
            "in --data, as generate --match-motion makes them (the baselines are not matched).",
            rich_help_panel=OUTPUT,
        ),
    ] = False,
    match_audio: Annotated[float | None, match_audio_option(OUTPUT)] = None,
    as_json: Annotated[bool, json_flag("the scores")] = False,
) -> None:
    """Score the agent on held-out test data, beside the trivial baselines.

    Scores: PCK, L1, FID, W1 speed/acceleration, beat consistency (BC), diversity ratio and
    the grounding gaps. Under each speaker: its `median` pose and `retrieval` baselines (from
    all of its train split in --data), the unadapted `source` model, and the BC of the real
    poses (`truth`).
    """
    from personalize.data.speaker_dir import list_speakers
    from personalize.matching import MotionLibrary

    audio_weight = match_audio_weight(match_audio, match_motion)
    agent = load_agent(agent_dir)
    known = agent.registry.names()
    with spinner("loading test data", not as_json):
        if speaker is not None:
            agent.registry.get(speaker)
            tests = {speaker: load_data(data, speaker, "test")}
        else:
            in_data = list_speakers(data)
            found = {n: held_out_data(data, n) for n in known if n in in_data}
            tests = {n: exp for n, exp in found.items() if exp is not None}
            if not tests:
                raise DataError(
                    f"{str(data)!r} holds no test data of the agent's speakers "
                    f"({', '.join(known)}); it has {', '.join(in_data) or 'no speaker folders'}"
                )
    scores: dict[str, dict[str, float]] = {}
    table: dict[str, dict[str, dict[str, float]]] = {}
    matching: dict[str, dict[str, float | int]] = {}
    for name, exp in tests.items():
        train = None  # the speaker's train split: for the baselines and for matching
        if baselines or match_motion:
            explain = baselines and not (match_motion or as_json)  # matching fails instead
            train = baseline_data(data, name, explain=explain)
        library = None
        if match_motion:
            if train is None:
                raise DataError(
                    f"--match-motion needs the train split of {name!r} in {str(data)!r}"
                )
            library = MotionLibrary.from_experience(train, audio_weight=audio_weight)
            matching[name] = library.summary()
        with spinner(f"evaluating {name}", not as_json):
            if baselines and train is not None:
                try:
                    rows = agent.evaluate(exp, speaker=name, baselines=train,
                                          motion_library=library)  # fmt: skip
                except DataError as error:  # e.g. no 64-frame window in the train split
                    if not as_json:
                        note(f"no baselines for {name!r}: {error}")
                else:
                    scores[name] = rows.pop("model")
                    table[name] = rows
                    continue
            scores[name] = agent.evaluate(exp, speaker=name, motion_library=library)
    if as_json:
        result = {"agent": str(agent_dir), "version": agent.version, "scores": scores,
                  "motion_matching": matching if match_motion else None}  # fmt: skip
        if baselines:
            result["baselines"] = table
        print_json(result)
        return
    title = f"{agent_dir} — version {agent.version}, test data {data}"
    if match_motion:
        title += ", after motion matching"
    out.print(scores_table(title, scores, table))
