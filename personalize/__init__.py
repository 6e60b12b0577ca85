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
from typing import TYPE_CHECKING, Any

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
