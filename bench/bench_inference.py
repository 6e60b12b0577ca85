"""Inference speed: gestures for 60 s of speech from a WAV file, features included.

For each preset, builds an agent (weights untrained: speed does not depend on their values),
writes 60 s of synthetic speech to a 16 kHz WAV file, and times ``agent.generate(path, ...)``:
reading the file, the log-mel features, the generator over half-overlapping 64-frame windows
and the cross-fade. Reports the median of ``--runs`` timed runs after ``--warmup`` runs, the
x-real-time factor (audio seconds per wall second) and a breakdown (features vs model), and
the time that motion matching adds (:func:`personalize.matching.match_motion` of the 60 s of
poses against a library of 2 minutes of the speaker's motion and speech: the default 10-frame
segment and speech weight, and on poses alone).

    python bench/bench_inference.py                      # cpu and paper presets
    python bench/bench_inference.py --presets cpu --runs 20 --json out.json

Target (docs/performance.md): under 0.3 s for 60 s of audio with the ``cpu`` preset on CPU.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import soundfile as sf
import torch

from personalize import Agent, synthetic
from personalize.data.audio import SAMPLE_RATE, audio_features
from personalize.data.experience import Experience
from personalize.data.poses import PoseStats
from personalize.inference import generate_sequence
from personalize.matching import MotionLibrary, match_motion
from personalize.model import GestureModel, preset_config
from personalize.registry import Registry, SpeakerRecord


def build_agent(preset: str, clip: synthetic.SynthClip, device: str) -> Agent:
    """An agent of ``preset`` with statistics of ``clip`` and one speaker, ``bench``."""
    torch.manual_seed(0)
    model = GestureModel(preset_config(preset)).to(device).eval()
    registry = Registry()
    registry.add(SpeakerRecord(name="bench", row=0, strategy="pretrain"))
    return Agent(model, PoseStats.fit(clip.poses), registry)


def median_time(fn, runs: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="cpu,paper", help="comma-separated presets")
    parser.add_argument("--seconds", type=float, default=60.0, help="audio length (default 60)")
    parser.add_argument("--runs", type=int, default=7, help="timed runs (median reported)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed warm-up runs")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--json", type=Path, help="also write the results as JSON here")
    args = parser.parse_args(argv)

    style = synthetic.make_style("bench", seed=0)
    clip = synthetic.synthesize_clip(style, args.seconds, seed=0, name="bench")
    print(
        f"# {args.seconds:.0f} s of speech, device {args.device}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, {platform.processor() or platform.machine()}"
    )
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "speech.wav"
        sf.write(wav, clip.wave, SAMPLE_RATE, subtype="PCM_16")
        feats = audio_features(wav)
        recorded = synthetic.synthesize_clip(style, 120.0, seed=1, name="bench")
        recorded_speech = Experience.from_arrays(
            "bench", audio_features(recorded.wave, SAMPLE_RATE), recorded.poses
        )
        poses_only = MotionLibrary.from_experience(recorded_speech, audio_weight=0.0)
        library = MotionLibrary.from_experience(recorded_speech)  # the default speech weight
        for preset in [p.strip() for p in args.presets.split(",") if p.strip()]:
            agent = build_agent(preset, clip, args.device)
            total = median_time(
                lambda a=agent: a.generate(wav, speaker="bench"), args.runs, args.warmup
            )
            features = median_time(lambda: audio_features(wav), args.runs, args.warmup)
            model = median_time(
                lambda a=agent: generate_sequence(a.model, a.stats, feats, 0),
                args.runs, args.warmup,
            )  # fmt: skip
            poses = agent.generate(wav, speaker="bench")
            matching = median_time(
                lambda p=poses: match_motion(p, library, audio=feats), args.runs, args.warmup
            )
            pose_matching = median_time(
                lambda p=poses: match_motion(p, poses_only), args.runs, args.warmup
            )
            row = {
                "preset": preset,
                "audio_seconds": args.seconds,
                "pose_frames": int(len(poses)),
                "median_seconds": total,
                "x_real_time": args.seconds / total,
                "features_seconds": features,
                "model_seconds": model,
                "matching_seconds": matching,
                "matching_audio_weight": library.audio_weight,
                "pose_matching_seconds": pose_matching,
                "matching_candidates": len(library),
                "generator_parameters": sum(p.numel() for p in agent.model.generator.parameters()),
                "runs": args.runs,
                "device": args.device,
                "threads": torch.get_num_threads(),
            }
            results.append(row)
            print(
                f"{preset:>6}: {total:.3f} s for {args.seconds:.0f} s of audio "
                f"({row['x_real_time']:.0f}x real time; features {features:.3f} s, "
                f"model {model:.3f} s; {len(poses)} frames; median of {args.runs}); "
                f"motion matching adds {matching:.3f} s ({len(library)} candidate stretches, "
                f"speech weight {library.audio_weight:g}; {pose_matching:.3f} s on poses only)"
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    assert all(np.isfinite(r["median_seconds"]) for r in results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
