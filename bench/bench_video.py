"""How fast is video extraction? Frames per second on the street fixture, extrapolated.

Times ``personalize.data.video.extract_video`` end to end on ``../shared/fixtures/video/
street.mp4`` (1280x720, 50 fps, 4.1 s), and its decoding pass alone, then extrapolates to two
minutes of 720p video at 30 fps (3600 decoded frames, 1800 analysed at stride 2): the
issue-12 goal is at most 3 minutes on 2 cores. Prints the machine's load average beside the
numbers, since on a shared machine they say as much about the neighbours as about the code.

    OMP_NUM_THREADS=1 python bench/bench_video.py     # needs pip install "personalize[video]"
    python bench/bench_video.py --video talk.mp4 --json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from personalize.data.video import decode, extract_video
from personalize.data.video.pipeline import default_stride

FIXTURE = (
    Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "video" / "street.mp4"
)
TARGET_SECONDS, TARGET_FPS = 120.0, 30.0
GOAL_S = 180.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--video", type=Path, default=FIXTURE)
    parser.add_argument("--landmarker", choices=("holistic", "pose"), default="holistic")
    parser.add_argument("--json", action="store_true", help="print the record as JSON")
    args = parser.parse_args()

    info = decode.probe(args.video)
    stride = default_stride(info.fps)
    load_before = os.getloadavg()

    start = time.perf_counter()
    kept = sum(1 for _ in decode.iter_frames(info, stride))
    decode_s = time.perf_counter() - start
    decoded = info.frames or round(info.duration * info.fps)

    stamps: list[float] = []
    start = time.perf_counter()
    extraction = extract_video(
        args.video,
        stride=stride,
        landmarker=args.landmarker,
        progress=lambda done, total: stamps.append(time.perf_counter()),
    )
    total_s = time.perf_counter() - start
    analysed = extraction.quality.analysed_frames
    # The analysed-frame loop (decoding its frames + the landmark model) is timed between the
    # first and the last progress call; the rest (probe, audio, model start, tracking,
    # features) is the overhead.
    loop_per_analysed = (stamps[-1] - stamps[0]) / max(len(stamps) - 1, 1)
    per_decoded = decode_s / decoded
    per_landmarks = max(loop_per_analysed - stride * per_decoded, 0.0)
    overhead_s = total_s - loop_per_analysed * analysed
    target_decoded = TARGET_SECONDS * TARGET_FPS
    target_analysed = target_decoded / default_stride(TARGET_FPS)
    estimate = (
        target_decoded * per_decoded
        + target_analysed * per_landmarks
        + overhead_s  # mostly fixed: imports, model start (audio decoding is ~1 s a minute)
    )
    record = {
        "video": str(args.video),
        "size": f"{info.width}x{info.height}",
        "video_fps": info.fps,
        "stride": stride,
        "landmarker": args.landmarker,
        "decoded_frames": decoded,
        "analysed_frames": analysed,
        "kept_frames_decode_pass": kept,
        "decode_s": round(decode_s, 2),
        "extract_s": round(total_s, 2),
        "analysed_fps": round(analysed / total_s, 2),
        "video_fps_processed": round(decoded / total_s, 2),
        "ms_per_decoded_frame": round(1000 * per_decoded, 1),
        "ms_per_analysed_frame_landmarks": round(1000 * per_landmarks, 1),
        "overhead_s": round(overhead_s, 2),
        "estimate_2min_720p30_s": round(estimate, 1),
        "goal_s": GOAL_S,
        "meets_goal": estimate <= GOAL_S,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "cpu_count": os.cpu_count(),
        "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
    }
    if args.json:
        print(json.dumps(record, indent=2))
        return
    print(
        f"{args.video.name}: {info.width}x{info.height} at {info.fps:g} fps, {decoded} frames, "
        f"stride {stride} -> {analysed} analysed, landmarker {args.landmarker}"
    )
    print(
        f"  extract_video: {total_s:.1f} s = {analysed / total_s:.2f} analysed frames/s "
        f"({decoded / total_s:.2f} video frames/s); decoding alone {decode_s:.1f} s "
        f"({1000 * per_decoded:.1f} ms/frame), landmark model {1000 * per_landmarks:.0f} "
        f"ms/analysed frame, the rest {overhead_s:.1f} s"
    )
    print(
        f"  2 min of 720p at 30 fps ({target_decoded:.0f} frames, {target_analysed:.0f} "
        f"analysed): about {estimate:.0f} s (goal <= {GOAL_S:.0f} s: "
        f"{'met' if estimate <= GOAL_S else 'NOT met'})"
    )
    print(
        f"  OMP_NUM_THREADS={record['omp_num_threads']}, {record['cpu_count']} CPUs, load "
        f"average {load_before[0]:.1f} before / {os.getloadavg()[0]:.1f} after"
    )


if __name__ == "__main__":
    main()
