"""Issue 11: does sampling at inference make the generator move more? Mode and style sampling.

Two ways the thesis's Mix-StAGE (ch. 4) could add variety without training anything:

- **mode sampling**: the hard mixture takes the classifier H's most likely mode per frame
  (:meth:`personalize.model.generator.Generator.mixture_weights`); here the mode is drawn from
  H's softmax at temperature ``tau`` instead (Gumbel-max), one draw per segment of ``L``
  frames so that the mode does not flip every frame, then smoothed as the default is;
- **style sampling**: Gaussian noise on the speaker's style row, one draw per window, scaled to
  the spread of the known speakers' rows (an adapter speaker's row is its adapter's).

Each target speaker is learned from a saved source (the benchmark's 2-minute subset of
``--seed``) or read from an ``--agent`` that knows them, then scored on its held-out windows as
the benchmark scores them (:func:`personalize.evaluation.evaluate_model`), once per variant,
beside the median, retrieval and unadapted-source baselines of the same subset. The variants replace
``Generator.mixture_weights`` or hook the style table for the duration of one scoring only:
this is an experiment harness, the library has no such option (``docs/results.md`` says why).

A third kind trains nothing and samples nothing: ``gain:G`` moves every generated window's
poses ``G`` times as far from that window's own mean pose (twelfth session: how much PCK the
diversity target costs when the spread is simply scaled up).

A fourth trains nothing either: ``match:L`` is motion matching (eighteenth session,
:mod:`personalize.matching`, with ``L``-frame segments): every generated window is snapped to
the real motion of the speaker's 2 training minutes. Does snapping a blurred generation to
real gestures buy spread without costing PCK? ``match:L:W`` adds the speech term of weight
``W`` to the matching cost (twentieth session; ``match:L`` is ``match:L:0``, poses only, as the
eighteenth session measured it, whatever the library's default).

Variants: ``argmax`` (the default), ``mode:TAU:L``, ``style:SCALE``, ``gain:G``, ``match:L``,
``match:L:W``.

Usage::

    OMP_NUM_THREADS=1 python bench/bench_sampling.py --source runs/synthetic-2min/source \
        [--strategy adapter] [--save-agent DIR] [--variants argmax,mode:1:16,style:1] \
        [--json out.json]
    OMP_NUM_THREADS=1 python bench/bench_sampling.py --agent DIR [--variants ...]
    python bench/bench_sampling.py --summarize seed0.json seed1.json seed2.json [--corpus check]

``--summarize`` prints the mean over the given runs (one per seed) of every variant and
baseline: PCK with its spread over the seeds, issue 11's per-speaker targets (PCK margin over
max(median, retrieval), diversity ratio, grounding gap, BC against the truth's) with how many
of the four speakers meet each, FID and the W1 distances of speed and acceleration.

The source or agent folder is copied first; it is never changed. ``--corpus check`` uses the
check corpus of real speakers' statistics (``bench/check_corpus.py``) instead of the default
synthetic one; its source is ``bench_pretrain.py --corpus check``'s.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import torch
import torch.nn.functional as F

from personalize import Agent, synthetic
from personalize.baselines import baseline_scores
from personalize.evaluation import evaluate_model
from personalize.matching import MotionLibrary, match_motion
from personalize.model.generator import Generator

BASELINES = ("median", "retrieval", "source")
DEFAULT_VARIANTS = "argmax,mode:1:8,mode:1:16,mode:1:64,mode:0.5:16,style:0.5,style:1,style:2"


def sampled_mode_weights(
    mode_logits: torch.Tensor, tau: float, segment: int, smoothing: int, rng: torch.Generator
) -> torch.Tensor:
    """``(B, M, T)`` one-hot weights of modes drawn from ``softmax(logits / tau)``.

    One Gumbel draw per mode and segment of ``segment`` frames (held over the segment), then
    the same moving average over ``smoothing`` frames as the default hard mixture.
    """
    b, m, t = mode_logits.shape
    segments = -(-t // segment)
    uniform = torch.rand((b, m, segments), generator=rng).clamp_(1e-9, 1 - 1e-9)
    gumbel = (-torch.log(-torch.log(uniform))).repeat_interleave(segment, dim=2)[:, :, :t]
    logp = torch.log_softmax(mode_logits, dim=1)
    choice = (logp / tau + gumbel).argmax(dim=1)
    weights = F.one_hot(choice, m).to(mode_logits.dtype).transpose(1, 2)
    if smoothing > 1:
        padded = F.pad(weights, (smoothing // 2, smoothing - 1 - smoothing // 2), mode="replicate")
        weights = F.avg_pool1d(padded, smoothing, stride=1)
    return weights


@contextlib.contextmanager
def mode_sampling(tau: float, segment: int, seed: int) -> Iterator[None]:
    """Inside the block, every hard mixture without labels samples its modes."""
    rng = torch.Generator().manual_seed(seed)
    original = Generator.mixture_weights

    def weights(self: Generator, mode_logits: torch.Tensor, modes: torch.Tensor | None = None):
        if modes is not None or self.config.mixture != "hard":
            return original(self, mode_logits, modes)
        return sampled_mode_weights(mode_logits, tau, segment, self.config.mixture_smoothing, rng)

    Generator.mixture_weights = weights
    try:
        yield
    finally:
        Generator.mixture_weights = original


def style_spread(agent: Agent) -> float:
    """Mean over dimensions of the std of the known speakers' style rows."""
    table = agent.model.generator.style.weight.detach()
    rows = []
    for name in agent.registry.names():
        adapter = getattr(agent.generator_for(name), "adapter", None)
        rows.append(adapter.style.detach() if adapter is not None else table[agent._row(name)])
    return float(torch.stack(rows).std(dim=0).mean())


@contextlib.contextmanager
def style_sampling(agent: Agent, scale: float, seed: int) -> Iterator[None]:
    """Inside the block, the style row gets noise of std ``scale`` × :func:`style_spread`."""
    rng = torch.Generator().manual_seed(seed)
    std = scale * style_spread(agent)

    def hook(module, inputs, output):
        return output + std * torch.randn(output.shape, generator=rng)

    handle = agent.model.generator.style.register_forward_hook(hook)
    try:
        yield
    finally:
        handle.remove()


@contextlib.contextmanager
def motion_gain(gain: float) -> Iterator[None]:
    """Inside the block, every generated window's poses move ``gain`` times as far from that
    window's own mean pose (no truth used): the plainest way to trade PCK for spread."""
    from personalize import evaluation

    generate = evaluation.generate_for_windows

    def scaled(*args, **kwargs):
        poses = generate(*args, **kwargs)
        mean = poses.mean(axis=1, keepdims=True)
        return mean + gain * (poses - mean)

    evaluation.generate_for_windows = scaled
    try:
        yield
    finally:
        evaluation.generate_for_windows = generate


@contextlib.contextmanager
def motion_matching(
    agent: Agent, subsets: dict, length: int, audio_weight: float = 0.0
) -> Iterator[None]:
    """Inside the block, generated windows are snapped to the speaker's own training motion
    (with the speech term of weight ``audio_weight`` in the cost)."""
    from personalize import evaluation

    generate = evaluation.generate_for_windows
    libraries = {
        agent._row(name): MotionLibrary.from_experience(train, length, audio_weight)
        for name, train in subsets.items()
    }

    def matched(model, stats, windows, speaker_row, generator=None):
        poses = generate(model, stats, windows, speaker_row, generator)
        return match_motion(poses, libraries[speaker_row], audio=windows.audio)

    evaluation.generate_for_windows = matched
    try:
        yield
    finally:
        evaluation.generate_for_windows = generate


def parse_variant(variant: str) -> tuple[str, tuple[float, ...]]:
    """``(kind, values)`` of one variant name, checked before anything is learned.

    Raises:
        SystemExit: naming the variant and the accepted forms.
    """
    kind, *values = variant.split(":")
    counts = {"argmax": (0,), "mode": (2,), "style": (1,), "gain": (1,), "match": (1, 2)}
    try:
        numbers = tuple(float(v) for v in values)
    except ValueError:
        numbers = None
    if kind not in counts or numbers is None or len(numbers) not in counts[kind]:
        raise SystemExit(
            f"unknown variant {variant!r}: argmax, mode:TAU:L, style:SCALE, gain:G, match:L "
            "or match:L:W"
        )
    return kind, numbers


def variant_context(agent: Agent, variant: str, seed: int, subsets: dict):
    """The context manager of one variant name (see the module docstring).

    ``A+B`` applies both, ``A`` first: ``gain:1.1+match:10`` scales the generated motion, then
    snaps the scaled windows to the speaker's own.
    """
    if "+" in variant:
        stack = contextlib.ExitStack()
        for part in variant.split("+"):
            stack.enter_context(variant_context(agent, part, seed, subsets))
        return stack
    kind, values = parse_variant(variant)
    if kind == "match":
        return motion_matching(agent, subsets, int(values[0]), *values[1:])
    if kind == "mode":
        return mode_sampling(values[0], int(values[1]), seed)
    if kind == "style":
        return style_sampling(agent, values[0], seed)
    if kind == "gain":
        return motion_gain(values[0])
    return contextlib.nullcontext()


def score(agent: Agent, target) -> dict[str, float]:
    """The benchmark's scores of one target on its held-out windows."""
    row, generator = agent._row(target.name), agent.generator_for(target.name)
    return evaluate_model(agent.model, agent.stats, target.test, row, generator)


def load_corpus(name: str):
    """The default synthetic corpus, or the check corpus of real speakers' statistics."""
    if name == "check":
        from check_corpus import make_check_corpus

        return make_check_corpus(0)
    return synthetic.make_corpus(seed=0)


def summarize(paths: list[Path], corpus) -> None:
    """Print the seeds' mean of every variant of the runs in ``paths`` (see the docstring)."""
    import numpy as np

    from personalize.evaluation import truth_scores

    runs = [json.loads(p.read_text()) for p in paths]
    names = [t.name for t in corpus.targets]
    truth_bc = np.array([truth_scores(t.test)["bc"] for t in corpus.targets])

    def per_seed(variant: str, key: str) -> np.ndarray:  # (seeds, speakers)
        if variant in BASELINES:
            return np.array([[r["baselines"][n][variant][key] for n in names] for r in runs])
        return np.array([[r[variant][n][key] for n in names] for r in runs])

    def cells(values, fmt: str) -> str:
        return " / ".join(format(v, fmt) for v in values)

    reference = np.maximum(per_seed("median", "pck"), per_seed("retrieval", "pck"))
    print(f"{len(runs)} runs; per speaker {' / '.join(names)}; truth's BC {cells(truth_bc, '.3f')}")
    variants = [k for k in runs[0] if k != "baselines"]
    for variant in [*variants, *BASELINES]:
        pck = per_seed(variant, "pck")
        over_seeds, per_speaker = pck.mean(axis=1).std(), cells(pck.mean(0), ".3f")
        line = f"{variant:18s} PCK {pck.mean():.3f} ± {over_seeds:.3f} [{per_speaker}]"
        if variant not in BASELINES:
            margin = (pck - reference).mean(0)
            spread = per_seed(variant, "diversity").mean(0)
            gap = per_seed(variant, "grounding_pck").mean(0)
            bc = (per_seed(variant, "bc").mean(0) / truth_bc - 1) * 100
            line += (
                f" | margin [{cells(margin, '+.3f')}] {(margin >= 0.03).sum()}/4"
                f" | diversity [{cells(spread, '.2f')}] {(spread >= 0.85).sum()}/4"
                f" | grounding [{cells(gap, '.3f')}] {(gap >= 0.05).sum()}/4"
                f" | BC vs truth [{cells(bc, '+.1f')} %] {(np.abs(bc) <= 10).sum()}/4"
            )
        fid, speed, accel = (per_seed(variant, k).mean() for k in ("fid", "w1_speed", "w1_accel"))
        line += f" | FID {fid:.1f} | W1 speed {speed:.0f} | W1 accel {accel:.0f}"
        print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--source", type=Path, help="a saved source agent: learn the targets")
    where.add_argument("--agent", type=Path, help="a saved agent that knows the targets")
    where.add_argument("--summarize", type=Path, nargs="+", help="runs' --json files")
    parser.add_argument("--corpus", choices=("synthetic", "check"), default="synthetic")
    parser.add_argument("--strategy", default="adapter")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", default=DEFAULT_VARIANTS)
    parser.add_argument("--save-agent", type=Path, help="keep the learned agent here")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.summarize:
        summarize(args.summarize, load_corpus(args.corpus))
        return
    variants = args.variants.split(",")
    for part in (p for variant in variants for p in variant.split("+")):
        parse_variant(part)  # a typo fails now, not after minutes of learning

    corpus = load_corpus(args.corpus)
    targets = corpus.targets
    subsets = {t.name: t.train.subset(minutes=2, seed=args.seed) for t in targets}
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "agent"
        shutil.copytree(args.agent or args.source, copy, ignore=shutil.ignore_patterns(".lock"))
        agent = Agent.load(copy)
        if args.source:
            for target in targets:
                torch.manual_seed(args.seed)
                agent.learn_speaker(target.name, subsets[target.name], args.strategy, holdout=0,
                                    seed=args.seed)  # fmt: skip
            if args.save_agent:
                shutil.copytree(copy, args.save_agent, ignore=shutil.ignore_patterns(".lock"))
        agent.model.eval()
        results: dict[str, dict] = {"baselines": {}}
        for target in targets:
            base = baseline_scores(subsets[target.name], target.test, agent.stats, source=agent)
            results["baselines"][target.name] = {k: base[k] for k in BASELINES}
        for variant in variants:
            with variant_context(agent, variant, args.seed, subsets), torch.no_grad():
                results[variant] = {t.name: score(agent, t) for t in targets}

    names = [t.name for t in targets]
    learned = args.strategy if args.source else f"agent {args.agent}"
    print(f"{learned}, {args.corpus} corpus, seed {args.seed}; per speaker {' / '.join(names)}")

    def cells(scores: dict, key: str, digits: int) -> str:
        return " / ".join(f"{scores[n][key]:.{digits}f}" for n in names)

    for variant in variants:
        s = results[variant]
        print(f"  {variant:12s} PCK {cells(s, 'pck', 3)} | diversity {cells(s, 'diversity', 2)}"
              f" | grounding {cells(s, 'grounding_pck', 3)} | FID {cells(s, 'fid', 1)}"
              f" | W1 accel {cells(s, 'w1_accel', 0)}")  # fmt: skip
    for name in BASELINES:
        s = {n: results["baselines"][n][name] for n in names}
        print(f"  *{name}*{' ' * (10 - len(name))} PCK {cells(s, 'pck', 3)} | diversity "
              f"{cells(s, 'diversity', 2)}")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
