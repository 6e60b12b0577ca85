"""Writing the synthetic corpus to disk in the speaker-folder format of SPEC 9."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from personalize.data.audio import SAMPLE_RATE
from personalize.data.poses import FPS
from personalize.errors import ConfigError, DataError
from personalize.storage import atomic_directory
from personalize.synthetic.corpus import Corpus, make_corpus
from personalize.synthetic.styles import GENERATOR_VERSION

FORMAT_VERSION = 1
"""Version of the on-disk ``corpus.json`` written by :func:`write_corpus`."""


def write_corpus(
    corpus: Corpus | int,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    **sizes: float,
) -> Path:
    """Write the corpus as ``<out>/<speaker>/{train,test}/clip_NNN.{wav,npz}`` plus corpus.json.

    Each ``.wav`` is 16 kHz mono 32-bit float (so its features read back bit-identical), each
    ``.npz`` holds ``poses`` ((T, 52, 2) float32) and ``fps`` (15). ``corpus.json`` records the
    seed, sizes and every speaker's style. The folder is built next to ``out_dir`` and renamed
    into place by :func:`personalize.storage.atomic_directory`, so a failed write leaves
    nothing half-done (and an existing ``out_dir`` untouched).

    Args:
        corpus: a :class:`Corpus`, or a seed to generate one with ``sizes``.
        out_dir: destination folder; must not exist or be empty unless ``overwrite``.
        overwrite: replace an existing non-empty ``out_dir``.
        **sizes: keyword arguments of :func:`make_corpus` when ``corpus`` is a seed.

    Returns:
        the path of the written folder.

    Raises:
        DataError: if ``out_dir`` exists and is not empty (and ``overwrite`` is False).
        ConfigError: on bad sizes, or sizes given together with a :class:`Corpus`.
    """
    import soundfile as sf

    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise DataError(
            f"{str(out)!r} already exists and is not empty; choose another folder or pass "
            "overwrite=True (--overwrite)"
        )
    if isinstance(corpus, Corpus):
        if sizes:
            raise ConfigError(f"sizes {sorted(sizes)} only apply when corpus is a seed")
    elif isinstance(corpus, (int, np.integer)):
        corpus = make_corpus(int(corpus), **sizes)
    else:
        raise ConfigError(f"corpus must be a Corpus or an int seed, got {type(corpus).__name__}")
    with atomic_directory(out, replace=True) as tmp:
        meta_speakers = {}
        for spk in corpus.speakers:
            for split, exp in (("train", spk.train), ("test", spk.test)):
                folder = tmp / spk.name / split
                folder.mkdir(parents=True)
                for i, (spec, clip) in enumerate(zip(spk.specs(split), exp.clips, strict=True)):
                    synth = spk.synthesize(split, i, features=False)
                    sf.write(folder / f"{spec.stem}.wav", synth.wave, SAMPLE_RATE, "FLOAT")
                    np.savez(folder / f"{spec.stem}.npz", poses=clip.poses, fps=np.int64(FPS))
            meta_speakers[spk.name] = {
                "role": spk.style.role,
                "style": spk.style.to_dict(),
                "train": {"clips": len(spk.train.clips), "seconds": spk.train.duration},
                "test": {"clips": len(spk.test.clips), "seconds": spk.test.duration},
            }
        meta = {
            "format_version": FORMAT_VERSION,
            "generator": "personalize.synthetic",
            "generator_version": GENERATOR_VERSION,
            "seed": corpus.seed,
            "sample_rate": SAMPLE_RATE,
            "fps": FPS,
            "source": corpus.source.name,
            "targets": [t.name for t in corpus.targets],
            "speakers": meta_speakers,
        }
        (tmp / "corpus.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return out
