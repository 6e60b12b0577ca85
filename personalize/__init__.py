"""personalize: continual personalization of co-speech gesture generation.

Adapt a pretrained speech-to-gesture generator to new speakers from about two minutes of
their data each, one after another, without forgetting the earlier ones.

    from personalize import Agent, synthetic
    corpus = synthetic.make_corpus(seed=0)
    agent = Agent.pretrain(corpus.source.train, preset="cpu")
    agent.learn_speaker("maher", corpus.targets[0].train.subset(minutes=2), strategy="cdiffgan")
    poses = agent.generate("talk.wav", speaker="maher")   # (T, 52, 2) at 15 fps
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import TYPE_CHECKING, Any

# OpenMP workers that sleep instead of spinning while they wait: on a machine with other work
# a spinning pool is many times slower (bench/bench_threads.py, docs/performance.md). It only
# takes effect if set before torch loads OpenMP, so it is set here, on importing personalize,
# unless the user chose a policy or torch is already loaded (then personalize.threads falls
# back to leaving busy cores alone).
if "torch" not in sys.modules:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
_OMP_PASSIVE = os.environ.get("OMP_WAIT_POLICY", "").strip().upper() == "PASSIVE" and (
    "torch" not in sys.modules
)

__version__ = "0.1.0"

if TYPE_CHECKING:  # pragma: no cover
    from personalize import metrics, synthetic
    from personalize.agent import Agent
    from personalize.data.experience import Experience

_LAZY = {
    "Agent": ("personalize.agent", "Agent"),
    "Experience": ("personalize.data.experience", "Experience"),
    "synthetic": ("personalize.synthetic", None),
    "metrics": ("personalize.metrics", None),
}

__all__ = ["Agent", "Experience", "__version__", "metrics", "synthetic"]


def __getattr__(name: str) -> Any:
    # Lazy so that `import personalize` (and the CLI's --help) stays fast.
    if name not in _LAZY:
        raise AttributeError(f"module 'personalize' has no attribute {name!r}")
    module_name, attr = _LAZY[name]
    module = importlib.import_module(module_name)
    value = module if attr is None else getattr(module, attr)
    globals()[name] = value
    return value
