"""What the agent keeps of each learned speaker: the :class:`SpeakerMemory` record.

It sits below the strategies and the agent, which both use it: a strategy says what to keep
(``Strategy.keeps``), the agent stores and reloads it, and neither reaches into the other for
the type. It holds numpy arrays only, never a model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from personalize.data.experience import WINDOW, Experience, Windows

Keeps = Literal["nothing", "inputs", "real data"]
"""What a strategy may keep of a speaker (SPEC 5 table): nothing, input windows, or real data."""


@dataclass
class SpeakerMemory:
    """What the agent keeps for one learned speaker (never more than its strategy allows)."""

    speaker: str
    row: int
    kind: Keeps
    tensors: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def nbytes(self) -> int:
        """Bytes of the stored tensors."""
        return int(sum(a.nbytes for a in self.tensors.values()))

    @classmethod
    def of_experience(
        cls, speaker: str, row: int, kind: Keeps, experience: Experience
    ) -> SpeakerMemory:
        """What ``kind`` allows of ``experience``: its whole non-overlapping windows (the
        distinct data, not the hop-5 training views), inputs only unless ``"real data"``."""
        if kind == "nothing":
            return cls(speaker, row, kind)
        w = experience.windows(hop=WINDOW)
        tensors = {"audio": w.audio}
        if w.text is not None:
            tensors["text"] = w.text
        if kind == "real data":
            tensors["poses"] = w.poses
        return cls(speaker, row, kind, tensors)

    def windows(self) -> Windows:
        """The stored windows (poses zero-filled when only inputs are kept)."""
        audio = self.tensors["audio"]
        poses = self.tensors.get("poses")
        if poses is None:
            poses = np.zeros((len(audio), 64, 52, 2), np.float32)
        return Windows(audio=audio, poses=poses, text=self.tensors.get("text"))
