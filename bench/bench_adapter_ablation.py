"""What limits the ``adapter`` strategy (issue 16): variants measured per speaker and seed.

An adapter speaker changes nothing shared, so its final score in the continual benchmark is its
score right after it was learned from the source model. Each variant is therefore measured
without the sequential protocol: for every target speaker and seed, a private copy of the
source agent learns the speaker from ``target.train.subset(minutes=2, seed=seed)`` with
``seed=seed`` and ``holdout=0`` (the benchmark's settings), and the speaker is scored on its
test split as the benchmark scores it (:func:`personalize.continual.score_learned`). Recorded:
held-out PCK and FID (and the other R metrics), learning seconds (one thread), adapter bytes
and the bytes of the exported pack.

The source and the rows for ``joint`` and the trivial baselines come from a benchmark run
folder (``--bench``): ``personalize benchmark --out DIR`` for the synthetic corpus, or
``bench/check_corpus.py bench --out DIR`` for the check corpus. Results are appended to a JSON
file (``--json``), one record per (corpus, variant, target, seed); a rerun skips the records it
already holds, so a long sweep can be stopped and resumed. Usage::

    python bench/bench_adapter_ablation.py run --corpus synthetic \\
        --bench runs/ablation/synth-bench --variants default,shift-all \\
        --targets oliver,maher --seeds 0 --json runs/ablation/a.json
    python bench/bench_adapter_ablation.py table --json runs/ablation/a.json \\
        --bench synthetic=runs/ablation/synth-bench --bench check=runs/ablation/check-bench
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from personalize import Agent, synthetic  # noqa: E402
from personalize.augment import AudioMasking, RandomCrop, TimeStretch  # noqa: E402
from personalize.continual import Task, score_learned  # noqa: E402
from personalize.training import DecayToStart, LoopPlugin, audio_statistics  # noqa: E402

DECODER = ["decoder.0", "decoder.1", "decoder.2", "decoder.3"]
HEAD = [*DECODER, "output", "cluster"]
"""The default LoRA blocks before issue 16."""
AFTER_ENCODER = ["fuse", "unet", *HEAD]
"""Every block after the audio encoder (the encoder's features can still be cached)."""

OLD_DEFAULT = {
    "blocks": HEAD, "shifts": [], "rank": 4, "lr": 3e-3, "pose_modes": "source",
    "id_weight": 1.0,
}  # fmt: skip
"""The adapter's settings before issue 16 (every variant starts from them; the source's pose
modes, which every adapter used until issue 11's tenth session; L_id at the adapter's weight of
1, which applies to an adapter only before issue 11's fifteenth session)."""
ENCODER_TOO = ["encoder", *AFTER_ENCODER]
"""Shift deltas on the audio encoder as well (its features can no longer be cached)."""
NEW_DEFAULT = {"blocks": AFTER_ENCODER, "shifts": AFTER_ENCODER, "rank": 2}
"""Issue 16's first default (``lora-all-r2``, lr 3e-3), which the later variants change one
setting of; ``lora-all-r2-lr6`` is the default since the second round."""

LR6_SPEAKER = {**NEW_DEFAULT, "lr": 6e-3, "pose_modes": "speaker"}
"""The adapter's default since issue 11's tenth session (``lr6-speaker-modes``)."""

MILD_MASKS = {"time_masks": 1, "time_width": 10, "freq_masks": 1, "freq_width": 4}
"""One time mask of at most 0.1 s and one band of at most 4 mel bins per window."""

_VARIANTS: dict[str, dict] = {
    "default": {},  # the default before issue 16
    "shift-head": {"shifts": HEAD},
    "shift-all": {"shifts": AFTER_ENCODER},
    "shift-enc": {"shifts": ["encoder", *AFTER_ENCODER]},
    "lora-all": {"blocks": AFTER_ENCODER, "shifts": AFTER_ENCODER},
    "lora-all-r2": NEW_DEFAULT,  # issue 16's
    "shift-all-r8": {"shifts": AFTER_ENCODER, "rank": 8},
    "shift-all-r16": {"shifts": AFTER_ENCODER, "rank": 16},
    "shift-all-cos": {"shifts": AFTER_ENCODER, "schedule": "cosine"},
    "shift-all-450": {"shifts": AFTER_ENCODER, "iterations": 450, "schedule": "cosine"},
    "default-cos": {"schedule": "cosine"},
    "lora-all-r2-500": {**NEW_DEFAULT, "iterations": 500},
    "lora-all-r2-500-cos": {**NEW_DEFAULT, "iterations": 500, "schedule": "cosine"},
    "lora-all-r2-cos": {**NEW_DEFAULT, "schedule": "cosine"},
    "lora-all-r2-enc": {**NEW_DEFAULT, "shifts": ENCODER_TOO},
    "lora-all-r2-lr6": {**NEW_DEFAULT, "lr": 6e-3},
    "lora-all-r2-lr10": {**NEW_DEFAULT, "lr": 1e-2},
    "lora-all-r2-warm": {**NEW_DEFAULT, "warm_start": True},
    "lora-all-r2-enc-lr6": {**NEW_DEFAULT, "shifts": ENCODER_TOO, "lr": 6e-3},
    "lora-all-r2-enc-600": {**NEW_DEFAULT, "shifts": ENCODER_TOO, "iterations": 600},
    "r16": {"rank": 16},
    # issue 11: held-out motion of the default (lora-all-r2-lr6)
    "lr6-adv0.3": {**NEW_DEFAULT, "lr": 6e-3, "adv_weight": 0.3},
    "lr6-adv1": {**NEW_DEFAULT, "lr": 6e-3, "adv_weight": 1.0},
    "lr6-600": {**NEW_DEFAULT, "lr": 6e-3, "iterations": 600},
    "lr6-avg0.98": {**NEW_DEFAULT, "lr": 6e-3, "weight_average": 0.98},
    "lr6-600-avg0.99": {**NEW_DEFAULT, "lr": 6e-3, "iterations": 600, "weight_average": 0.99},
    # issue 11, tenth session: the speaker's own pose modes (the default since)
    "lr6-speaker-modes": {**NEW_DEFAULT, "lr": 6e-3, "pose_modes": "speaker"},
    "lr6-aligned-modes": {**NEW_DEFAULT, "lr": 6e-3, "pose_modes": "aligned"},
    # eleventh session: the two motion levers tried with the source's modes, again on the
    # speaker's modes (the default since the tenth)
    "lr6-speaker-adv0.3": {**NEW_DEFAULT, "lr": 6e-3, "pose_modes": "speaker", "adv_weight": 0.3},
    "lr6-speaker-aisle": {
        **NEW_DEFAULT,
        "lr": 6e-3,
        "pose_modes": "speaker",
        "importance_sampling": True,
    },
    # twelfth session: SpecAugment-style audio masking while the adapter learns
    # (personalize.augment.AudioMasking, seeded with the learn's seed); not settings of the
    # adapter but a loop plugin, given here as its bounds under "audio_masking"
    "lr6-speaker-mask": {
        **NEW_DEFAULT,
        "lr": 6e-3,
        "pose_modes": "speaker",
        "audio_masking": MILD_MASKS,
    },
    "lr6-speaker-mask-600": {
        **NEW_DEFAULT,
        "lr": 6e-3,
        "pose_modes": "speaker",
        "iterations": 600,
        "audio_masking": MILD_MASKS,
    },
    "lr6-speaker-spread1": {  # a loop plugin too (SpreadMatching), weight 1
        **NEW_DEFAULT,
        "lr": 6e-3,
        "pose_modes": "speaker",
        "spread_weight": 1.0,
    },
    "lr6-speaker-mask-2x20": {
        **NEW_DEFAULT,
        "lr": 6e-3,
        "pose_modes": "speaker",
        "audio_masking": {},  # AudioMasking's defaults: 2 time masks of <= 20 frames, 2 of 8 bins
    },
    # fifteenth session: why a multi-speaker source fails the adapter (L_id's pull). Since the
    # loop applies L_id only to speakers the style encoder learned (GanLoop.id_rows), which an
    # adapter's speaker never is, every variant here trains without it: this variant and
    # lr6-speaker-modes are then the same adapter
    "lr6-speaker-noid": {**NEW_DEFAULT, "lr": 6e-3, "pose_modes": "speaker", "id_weight": 0.0},
    # seventeenth session, each on the default (LR6_SPEAKER): the encoder's input normalized
    # with the new speaker's own per-band audio mean and std (PATS's per-speaker "muvar"
    # statistics) instead of the source's, set on the learner's private copy of the source
    "lr6-speaker-audionorm": {**LR6_SPEAKER, "audio_norm": "speaker"},
    # its learned counterpart: shift deltas on the encoder too (FiLM of its features)
    "lr6-speaker-enc": {**LR6_SPEAKER, "shifts": ENCODER_TOO},
    "lr6-speaker-enc-audionorm": {**LR6_SPEAKER, "shifts": ENCODER_TOO, "audio_norm": "speaker"},
    # an L1 term on frame-to-frame velocities (VelocityMatching, a loop plugin), so that a
    # stroke at the wrong time costs more than a held pose
    "lr6-speaker-vel1": {**LR6_SPEAKER, "velocity_weight": 1.0},
    "lr6-speaker-vel3": {**LR6_SPEAKER, "velocity_weight": 3.0},
    # twenty-first session: half of the speaker's windows slowed by up to 1.25 (TimeStretch, a
    # loop plugin seeded with the learn's seed; its bounds under "time_stretch")
    "lr6-speaker-stretch": {**LR6_SPEAKER, "time_stretch": {}},
    "lr6-speaker-stretch1.5": {**LR6_SPEAKER, "time_stretch": {"max_rate": 1.5}},
    # the control: the plugin with nothing stretched, so that the encoder runs on raw audio
    # at every step as in the two above (no cached encoder features) and only stretching differs
    "lr6-speaker-stretch-p0": {**LR6_SPEAKER, "time_stretch": {"probability": 0.0}},
    # twenty-third session: half of the batches cut to 48 (or 32) frames at a random start per
    # row (RandomCrop, a loop plugin seeded with the learn's seed; its bounds under
    # "random_crop"), so that the 28 windows are seen at many alignments, tempo kept; the
    # cached encoder features are cut too, so no control is needed (probability 0 is the default)
    "lr6-speaker-crop": {**LR6_SPEAKER, "random_crop": {}},
    "lr6-speaker-crop32": {**LR6_SPEAKER, "random_crop": {"frames": 32}},
    "lr6-speaker-crop-p1": {**LR6_SPEAKER, "random_crop": {"probability": 1.0}},
    # twenty-third session: the Cauchy reconstruction loss at scale c (z-units), whose minimizer
    # leans to the conditional mode where the L1's is the median
    "lr6-speaker-cauchy0.25": {**LR6_SPEAKER, "rec_loss": "cauchy", "rec_scale": 0.25},
    "lr6-speaker-cauchy0.5": {**LR6_SPEAKER, "rec_loss": "cauchy", "rec_scale": 0.5},
    "lr6-speaker-cauchy1": {**LR6_SPEAKER, "rec_loss": "cauchy", "rec_scale": 1.0},
    # the small gains of this input levers together: Cauchy at c = 1, time stretching
    # and mild audio masks (each under one learn's spread alone)
    "lr6-speaker-combined": {
        **LR6_SPEAKER,
        "rec_loss": "cauchy",
        "rec_scale": 1.0,
        "time_stretch": {},
        "audio_masking": MILD_MASKS,
    },
    # twenty-sixth session: decoupled decay of the deltas back to the source after every G step
    # (L2-SP, personalize.training.DecayToStart), bounding how far the 2 minutes can pull the
    # adapter from what the source learned from 20; about 1 / rate per weight under Adam
    "lr6-speaker-wd1": {**LR6_SPEAKER, "weight_decay": 1.0},
    "lr6-speaker-wd3": {**LR6_SPEAKER, "weight_decay": 3.0},
    "lr6-speaker-wd10": {**LR6_SPEAKER, "weight_decay": 10.0},
    "lr6-speaker-wd30": {**LR6_SPEAKER, "weight_decay": 30.0},
    # the same decay on the low-rank factors alone (a bench plugin, LowRankDecay): the shifts
    # and the style row, which move the rest pose, are left free
    "lr6-speaker-lrd3": {**LR6_SPEAKER, "low_rank_decay": 3.0},
    "lr6-speaker-lrd10": {**LR6_SPEAKER, "low_rank_decay": 10.0},
    "lr6-speaker-lrd30": {**LR6_SPEAKER, "low_rank_decay": 30.0},
    # twenty-eighth session: no adversarial term, the adapter as a pure L1 regressor (a ridge
    # readout of the frozen U-Net beats the default on ytch_prof, bench_readout.py).
    "lr6-speaker-adv0": {**LR6_SPEAKER, "adv_weight": 0.0},
}
VARIANTS = {name: {**OLD_DEFAULT, **v} for name, v in _VARIANTS.items()}
"""Adapter settings of each variant, explicit so that they do not follow ``AdapterConfig``'s
defaults (``lora-all-r2-lr6`` was the default from issue 16's second round,
``lr6-speaker-modes`` since issue 11's tenth session)."""

METRICS = ("pck", "fid", "bc", "diversity", "grounding_pck")
PF = ("pck", "fid")


def load_corpus(name: str, seed: int = 0) -> synthetic.Corpus:
    """The default synthetic corpus or the check corpus of ``bench/check_corpus.py``."""
    if name == "synthetic":
        return synthetic.make_corpus(seed=seed)
    from check_corpus import make_check_corpus

    return make_check_corpus(seed)


class SpreadMatching(LoopPlugin):
    """A generator term |std(generated) − std(true)| per pose dimension over the new speaker's
    frames of the batch, times ``weight`` (issue 11, twelfth session: a learned spread instead
    of a scaled one)."""

    def __init__(self, weight: float):
        self.weight = weight

    def g_losses(self, loop, batch, output) -> dict:
        rows = batch.current
        if batch.target is None or int(rows.sum()) < 2:
            return {}
        made, true = output.poses[rows], batch.target[rows]
        spread = made.reshape(-1, made.shape[-1]).std(dim=0)
        wanted = true.reshape(-1, true.shape[-1]).std(dim=0)
        return {"spread": self.weight * (spread - wanted).abs().mean()}


class VelocityMatching(LoopPlugin):
    """A generator term mean |Δgenerated − Δtrue| over the new speaker's rows, Δ the
    frame-to-frame difference of the z-normalized poses, times ``weight``."""

    def __init__(self, weight: float):
        self.weight = weight

    def g_losses(self, loop, batch, output) -> dict:
        rows = batch.current
        if batch.target is None or not bool(rows.any()):
            return {}
        made, true = output.poses[rows], batch.target[rows]
        made_v, true_v = made[:, 1:] - made[:, :-1], true[:, 1:] - true[:, :-1]
        return {"velocity": self.weight * (made_v - true_v).abs().mean()}


class LowRankDecay(DecayToStart):
    """:class:`DecayToStart` on the adapter's low-rank factors only (its 2-D parameters): the
    shift deltas (biases, norm scales and offsets) and the style row, which carry the new
    speaker's rest pose and scale, move freely; only the weight deltas, where the 2 minutes
    are memorized, are pulled back to the source."""

    def decayed(self, loop) -> list:
        return [p for p in loop.g_params if p.dim() == 2]


def learn_one(source: Agent, target, seed: int, settings: dict, in_place: bool = False) -> dict:
    """Learn one target from a private copy of ``source`` (or, ``in_place``, into ``source``
    itself: the sequence of a warm-start variant); its held-out scores and costs."""
    agent = source if in_place else copy.deepcopy(source)
    agent.path = None
    subset = target.train.subset(minutes=2, seed=seed)
    settings = dict(settings)
    masks = settings.pop("audio_masking", None)
    spread = settings.pop("spread_weight", None)
    if settings.pop("audio_norm", "source") == "speaker":
        if in_place:  # the statistics would stay with the learner for the next speakers
            raise ValueError("audio_norm='speaker' needs a private copy of the source")
        mean, std = audio_statistics([subset])
        agent.model.generator.audio_mean.copy_(torch.from_numpy(mean))
        agent.model.generator.audio_std.copy_(torch.from_numpy(std))
    plugins = [] if masks is None else [AudioMasking(seed=seed, **masks)]
    stretch = settings.pop("time_stretch", None)
    if stretch is not None:
        plugins.append(TimeStretch(seed=seed, **stretch))
    cut = settings.pop("random_crop", None)
    if cut is not None:
        plugins.append(RandomCrop(seed=seed, **cut))
    if spread is not None:
        plugins.append(SpreadMatching(spread))
    low_rank_decay = settings.pop("low_rank_decay", None)
    if low_rank_decay is not None:
        plugins.append(LowRankDecay(low_rank_decay))
    velocity = settings.pop("velocity_weight", None)
    if velocity is not None:
        plugins.append(VelocityMatching(velocity))
    report = agent.learn_speaker(
        target.name, subset, strategy="adapter", seed=seed, holdout=0.0, plugins=plugins,
        **settings,
    )  # fmt: skip
    row, _ = score_learned(agent, [Task(target.name, subset, target.test)], 1)
    with tempfile.TemporaryDirectory() as tmp:
        pack = agent.export_speaker(target.name, Path(tmp) / "pack.safetensors")
        pack_bytes = pack.stat().st_size
    return {
        **{k: float(row[k][0]) for k in METRICS if k in row},
        "seconds": report.seconds,
        "adapter_bytes": agent.registry.get(target.name).adapter_bytes,
        "pack_bytes": pack_bytes,
        "config": report.config,
    }


def _load(path: Path) -> list[dict]:
    return json.loads(path.read_text()) if path.is_file() else []


class _Said(logging.Handler):
    """Keeps the last message of the adapter strategy's log (where a warm start began)."""

    last = ""

    def emit(self, record: logging.LogRecord) -> None:
        self.last = record.getMessage()


def run(args) -> None:
    said = _Said()
    adapter_log = logging.getLogger("personalize.strategies.adapter")
    adapter_log.addHandler(said)
    adapter_log.setLevel(logging.INFO)
    out = Path(args.json)
    records = _load(out)
    done = {(r["corpus"], r["variant"], r["speaker"], r["seed"]) for r in records}
    corpus = load_corpus(args.corpus)
    source = Agent.load(Path(args.bench) / "source", device="cpu")
    source.path = None
    names = args.targets.split(",") if args.targets else [t.name for t in corpus.targets]
    seeds = [int(s) for s in args.seeds.split(",")]
    for seed in seeds:
        for variant in args.variants.split(","):
            settings = VARIANTS[variant]
            # A warm start depends on the speakers learned before: its targets are learned in
            # order into one copy of the source (the benchmark's sequence), all of them again
            # when any is missing.
            sequential = settings.get("warm_start", False)
            if sequential and all((args.corpus, variant, n, seed) in done for n in names):
                continue
            learner = copy.deepcopy(source) if sequential else source
            for name in names:
                key = (args.corpus, variant, name, seed)
                if key in done and not sequential:
                    continue
                start = time.perf_counter()
                result = learn_one(learner, corpus.speaker(name), seed, settings, sequential)
                if key in done:
                    continue
                record = {"corpus": args.corpus, "variant": variant, "speaker": name,
                          "seed": seed, **result}  # fmt: skip
                if sequential:
                    record["log"], said.last = said.last, ""
                records = _load(out) + [record]  # re-read: another process may append too
                out.write_text(json.dumps(records, indent=1))
                print(
                    f"{args.corpus} {variant:18s} {name:10s} seed {seed}: pck {result['pck']:.3f} "
                    f"fid {result['fid']:6.1f} learn {result['seconds']:5.1f} s "
                    f"pack {result['pack_bytes'] / 1000:.1f} KB "
                    f"({time.perf_counter() - start:.0f} s)",
                    flush=True,
                )


def _bench_rows(folder: Path, speakers: list[str], seeds: list[int]) -> dict[str, dict]:
    """Per seed, the mean over ``speakers`` of the final PCK/FID of every finished benchmark
    cell of the folder (joint; adapter and cdiffgan where the run has them) and of the
    baselines."""
    rows: dict[str, dict[int, dict[str, float]]] = {}
    strategies = sorted(p.name for p in (folder / "cells").iterdir()) if folder.is_dir() else []
    for seed in seeds:
        for strategy in strategies:
            cell = folder / "cells" / strategy / f"seed{seed}.json"
            if cell.is_file():
                c = json.loads(cell.read_text())
                idx = [c["speakers"].index(s) for s in speakers]
                final = {k: float(np.mean(np.array(c["R"][k])[-1][idx])) for k in PF}
                rows.setdefault(f"{strategy} (benchmark cell)", {})[seed] = final
        base = folder / "baselines" / f"seed{seed}.json"
        if base.is_file():
            b = json.loads(base.read_text())["scores"]
            for kind in ("median", "retrieval", "source"):
                vals = {
                    k: float(np.mean([b[s][kind][k] for s in speakers])) for k in ("pck", "fid")
                }
                rows.setdefault(f"*{kind}*", {})[seed] = vals
    return rows


def _fmt(values: list[float], digits: int) -> str:
    if not values:
        return "—"
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{np.mean(values):.{digits}f} ± {sd:.{digits}f}"


def _mean_or_dash(values: list[float]) -> str:
    return f"{np.mean(values):.3f}" if values else "—"


def table(args) -> None:
    # Several files (comma-separated) may hold parts of a sweep; a key measured twice keeps
    # its first record.
    records, seen = [], set()
    for path in args.json.split(","):
        for r in _load(Path(path)):
            key = (r["corpus"], r["variant"], r["speaker"], r["seed"])
            if key not in seen:
                seen.add(key)
                records.append(r)
    if args.variants:
        keep = args.variants.split(",")
        records = [r for r in records if r["variant"] in keep]
    benches = dict(b.split("=", 1) for b in args.bench or [])
    summary = {}
    for corpus in sorted({r["corpus"] for r in records}):
        rs = [r for r in records if r["corpus"] == corpus]
        variants = list(dict.fromkeys(r["variant"] for r in rs))
        speakers = sorted({r["speaker"] for r in rs})
        seeds = sorted({r["seed"] for r in rs})
        print(f"\n{corpus}: speakers {', '.join(speakers)}; seeds {seeds}")
        print("| variant | n | final PCK | final FID | learn s | pack KB | per speaker PCK |")
        print("|---|---|---|---|---|---|---|")
        for v in variants:
            vr = [r for r in rs if r["variant"] == v]
            # Per seed: the mean over the speakers this variant has for that seed (only seeds
            # with every speaker count, so that variants are compared on the same speakers).
            per_seed = {}
            for seed in seeds:
                sr = [r for r in vr if r["seed"] == seed]
                if {r["speaker"] for r in sr} == set(speakers):
                    per_seed[seed] = sr
            pck = [float(np.mean([r["pck"] for r in sr])) for sr in per_seed.values()]
            fid = [float(np.mean([r["fid"] for r in sr])) for sr in per_seed.values()]
            secs = [r["seconds"] for r in vr]
            pack = max(r["pack_bytes"] for r in vr) / 1000
            by_spk = " / ".join(_mean_or_dash([r["pck"] for r in vr if r["speaker"] == s])
                                for s in speakers)  # fmt: skip
            cost = f"{np.mean(secs):.0f} (max {max(secs):.0f})"
            print(f"| {v} | {len(per_seed)} | {_fmt(pck, 3)} | {_fmt(fid, 1)} | {cost} | "
                  f"{pack:.1f} | {by_spk} |")  # fmt: skip
            summary.setdefault(corpus, {})[v] = {
                "pck": pck, "fid": fid, "seconds": secs, "pack_kb": pack, "seeds": list(per_seed)
            }  # fmt: skip
        if corpus in benches:
            rows = _bench_rows(Path(benches[corpus]), speakers, seeds)
            for name, by_seed in rows.items():
                pck = [by_seed[s]["pck"] for s in seeds if s in by_seed]
                fid = [by_seed[s]["fid"] for s in seeds if s in by_seed]
                print(f"| {name} | {len(pck)} | {_fmt(pck, 3)} | {_fmt(fid, 1)} | | | |")
                summary.setdefault(corpus, {})[name] = {"pck": pck, "fid": fid}
            joint = rows.get("joint (benchmark cell)")
            if joint:
                _targets(summary[corpus], variants, joint)
            _motion_targets(rs, variants, Path(benches[corpus]))
    if args.summary:
        Path(args.summary).write_text(json.dumps(summary, indent=1))


def _targets(rows: dict, variants: list[str], joint: dict[int, dict]) -> None:
    """Issue 16's targets against joint: PCK ≥ 98 % and FID ≤ 1.5 × joint's, on the mean over
    the seeds both have and seed by seed."""
    print("\n| variant | seeds | PCK / joint's (mean of seeds) | FID / joint's | seed by seed |")
    print("|---|---|---|---|---|")
    for v in variants:
        scores = zip(rows[v]["pck"], rows[v]["fid"], strict=True)
        mine = dict(zip(rows[v]["seeds"], scores, strict=True))
        both = [s for s in mine if s in joint]
        if not both:
            continue
        p = np.mean([mine[s][0] for s in both]) / np.mean([joint[s]["pck"] for s in both])
        f = np.mean([mine[s][1] for s in both]) / np.mean([joint[s]["fid"] for s in both])
        each = ", ".join(
            f"{s}: {mine[s][0] / joint[s]['pck']:.1%} / {mine[s][1] / joint[s]['fid']:.2f}×"
            for s in both
        )
        print(f"| {v} | {len(both)} | {p:.1%} | {f:.2f}× | {each} |")


def _motion_targets(records: list[dict], variants: list[str], folder: Path) -> None:
    """Issue 11's per-speaker targets, means over the seeds: PCK margin over the better of
    ``median`` and ``retrieval`` (≥ 0.03; per seed, on that seed's subset), diversity ratio
    (≥ 0.85), BC relative to the truth's (within 10 %) and PCK grounding gap (≥ 0.05)."""
    speakers = list(dict.fromkeys(r["speaker"] for r in records))
    base = {}
    for seed in sorted({r["seed"] for r in records}):
        path = folder / "baselines" / f"seed{seed}.json"
        if path.is_file():
            base[seed] = json.loads(path.read_text())["scores"]
    if not base:
        return
    print(f"\nissue 11 per speaker ({' / '.join(speakers)}), means over seeds:")
    print("| variant | seeds | PCK − max(median, retrieval) | diversity | BC / truth's − 1 | "
          "grounding gap PCK | targets met |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for v in variants:
        cols: dict[str, list[float]] = {k: [] for k in ("margin", "div", "bc", "gap")}
        seeds_used: set[int] = set()
        for s in speakers:
            rs = [
                r for r in records if r["variant"] == v and r["speaker"] == s and r["seed"] in base
            ]
            seeds_used |= {r["seed"] for r in rs}
            b = {r["seed"]: base[r["seed"]][s] for r in rs}
            best = [
                max(b[r["seed"]]["median"]["pck"], b[r["seed"]]["retrieval"]["pck"]) for r in rs
            ]
            cols["margin"].append(
                float(np.mean([r["pck"] - m for r, m in zip(rs, best, strict=True)]))
            )
            cols["div"].append(float(np.mean([r["diversity"] for r in rs])))
            cols["bc"].append(
                float(np.mean([r["bc"] / b[r["seed"]]["truth"]["bc"] - 1 for r in rs]))
            )
            cols["gap"].append(float(np.mean([r["grounding_pck"] for r in rs])))
        met = (
            sum(m >= 0.03 for m in cols["margin"]),
            sum(d >= 0.85 for d in cols["div"]),
            sum(abs(x) <= 0.10 for x in cols["bc"]),
            sum(g >= 0.05 for g in cols["gap"]),
        )
        n = len(speakers)
        print(
            f"| {v} | {len(seeds_used)} | "
            + " | ".join(
                " / ".join(f"{x:+.3f}" if k in ("margin",) else f"{x:.2f}" if k == "div"
                           else f"{x:+.1%}" if k == "bc" else f"{x:.3f}" for x in cols[k])
                for k in ("margin", "div", "bc", "gap")
            )
            + f" | PCK {met[0]}/{n}, div {met[1]}/{n}, BC {met[2]}/{n}, gap {met[3]}/{n} |"
        )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    r = sub.add_parser("run")
    r.add_argument("--corpus", choices=("synthetic", "check"), required=True)
    r.add_argument("--bench", required=True, help="benchmark run folder holding source/")
    r.add_argument("--variants", default="default")
    r.add_argument("--targets", default="", help="comma-separated names (default: all)")
    r.add_argument("--seeds", default="0")
    r.add_argument("--json", required=True)
    t = sub.add_parser("table")
    t.add_argument("--json", required=True, help="result files, comma-separated")
    t.add_argument("--variants", default="", help="only these variants (default: all)")
    t.add_argument("--bench", action="append", help="CORPUS=DIR: joint and baselines from DIR")
    t.add_argument("--summary", default=None, help="write the table's numbers as JSON")
    args = parser.parse_args()
    {"run": run, "table": table}[args.what](args)


if __name__ == "__main__":
    main()
