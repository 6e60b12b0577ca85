"""Does ``cdiffgan`` keep the source speaker when the agent keeps its inputs?

The published protocol scores only the new speakers; an agent also serves its source speaker.
This learns the first target (2 minutes, cdiffgan defaults) from the cached default source
model twice — without source memory (the default) and with 2 minutes of the source speaker's
input windows kept, as ``Agent.pretrain(keep_inputs_minutes=2)`` keeps them — and scores the
source speaker's held-out data before and after.

    OMP_NUM_THREADS=2 python bench/bench_source_memory.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import default_source  # noqa: E402

from personalize import synthetic  # noqa: E402
from personalize.agent import source_inputs_memory  # noqa: E402


def main() -> None:
    torch.manual_seed(0)
    corpus = synthetic.make_corpus(seed=0)
    source, target = corpus.source, corpus.targets[0]
    experience = target.train.subset(minutes=2, seed=0)
    for keep in (False, True):
        agent = default_source(verbose=False)
        if keep:  # what pretraining with keep_inputs_minutes=2 (seed 0) stores
            agent.memory = {source.name: source_inputs_memory(source.train, 0, 2.0, 0)}
        before = agent.evaluate(source.test, speaker=source.name)
        report = agent.learn_speaker(target.name, experience, strategy="cdiffgan", holdout=0)
        after = agent.evaluate(source.test, speaker=source.name)
        print(json.dumps({
            "keep_source_inputs": keep, "seconds": round(report.seconds, 1),
            "source_before": before, "source_after": after,
            "new_speaker": agent.evaluate(target.test, speaker=target.name),
        }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
