"""A file that is not audio gives our one-line error and nothing else (issue 17, item 6).

librosa's way to its audioread fallback used to print a ``UserWarning`` ("PySoundFile failed.
Trying audioread instead.") and a ``FutureWarning`` before our error; audioread's stdlib
reader leaked a file handle on tiny files. These tests record every warning (``always``, a
garbage collection inside the block so leaked handles show) and require none, for bad files,
for good files, and for the ``personalize generate`` command a user runs.
"""

from __future__ import annotations

import gc
import os
import shutil
import struct
import subprocess
import sys
import warnings
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from personalize.data.audio import SAMPLE_RATE, audio_features, load_waveform
from personalize.errors import AudioError


def _png_bytes() -> bytes:
    """A valid 1x1 black PNG image, built by hand (no imaging library needed)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    header = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)  # 1x1, 8-bit RGB
    pixels = zlib.compress(b"\x00\x00\x00\x00")  # filter byte + one RGB pixel
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", pixels) + chunk(b"IEND", b"")
    )


NOT_AUDIO: dict[str, bytes] = {
    "text": b"hello\n",  # 6 bytes: audioread's stdlib reader hit EOF and leaked its handle
    "long text": b"speaker notes for the talk, not the talk itself\n" * 40,
    "png": _png_bytes(),
    "empty": b"",
    "fake riff": b"RIFF\x00\x00not really a wave file" * 10,
}


def _tone(seconds: float = 1.0, rate: int = SAMPLE_RATE) -> np.ndarray:
    """A 440 Hz tone at 0.3 amplitude, float32."""
    t = np.arange(int(seconds * rate)) / rate
    return (0.3 * np.sin(2 * np.pi * 440.0 * t)).astype(np.float32)


def _recorded(action: Callable[[], object]) -> tuple[object, list[warnings.WarningMessage]]:
    """Run ``action`` recording every warning, leaked file handles included."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result: object = action()
        except AudioError as error:
            result = error
        gc.collect()  # an unclosed file warns when it is collected
    return result, list(caught)


def _shown(caught: list[warnings.WarningMessage]) -> list[str]:
    return [f"{w.category.__name__}: {w.message} ({w.filename})" for w in caught]


@pytest.mark.parametrize("kind", sorted(NOT_AUDIO))
def test_a_non_audio_file_gives_one_line_and_no_warnings(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "talk.wav"
    path.write_bytes(NOT_AUDIO[kind])
    error, caught = _recorded(lambda: load_waveform(path))
    assert _shown(caught) == []
    assert isinstance(error, AudioError)
    message = str(error)
    assert "\n" not in message
    assert message.startswith(f"cannot read audio file {str(path)!r}: soundfile: ")
    assert message.endswith("Use a wav, flac, ogg or mp3 file")
    # What the second decoder said is there too: which one, or that none is installed.
    assert "audioread:" in message or "install ffmpeg" in message


def test_the_error_gives_libsndfile_words_not_the_path_twice(tmp_path: Path) -> None:
    path = tmp_path / "slides.wav"
    path.write_bytes(NOT_AUDIO["png"])
    with pytest.raises(AudioError) as info:
        audio_features(path)
    message = str(info.value)
    assert "soundfile: Format not recognised;" in message
    assert message.count(str(path)) == 1


@pytest.mark.parametrize(
    ("suffix", "subtype"),
    [(".wav", "PCM_16"), (".wav", "FLOAT"), (".flac", "PCM_24"), (".ogg", "VORBIS")],
)
def test_real_audio_loads_without_warnings(tmp_path: Path, suffix: str, subtype: str) -> None:
    path = tmp_path / f"talk{suffix}"
    sf.write(path, _tone(), SAMPLE_RATE, subtype=subtype)
    loaded, caught = _recorded(lambda: load_waveform(path))
    assert _shown(caught) == []
    data, rate = loaded
    assert rate == SAMPLE_RATE and data.shape == (SAMPLE_RATE,) and data.dtype == np.float32
    assert np.abs(data).max() == pytest.approx(0.3, abs=0.02)


def test_mp3_behind_a_wav_name_loads_without_warnings(tmp_path: Path) -> None:
    if "MP3" not in sf.available_formats():
        pytest.skip("this libsndfile has no MP3 support")
    path = tmp_path / "talk.wav"  # the name says wav, the bytes are MP3
    sf.write(path, _tone(2.0), SAMPLE_RATE, format="MP3")
    feats, caught = _recorded(lambda: audio_features(path))
    assert _shown(caught) == []
    assert feats.shape[1] == 64 and abs(len(feats) - 200) <= 10  # about 100 frames per second


def _ffmpeg() -> str:
    exe = shutil.which("ffmpeg")
    if exe is None:
        pytest.skip("ffmpeg is not installed: audioread has no decoder beyond soundfile's formats")
    return exe


def test_the_fallback_reads_what_soundfile_cannot_quietly(tmp_path: Path) -> None:
    """AAC in an MP4 container (an .m4a), named .wav: only audioread's ffmpeg decodes it."""
    ffmpeg = _ffmpeg()
    source = tmp_path / "tone.wav"
    stereo = np.stack([_tone(2.0), 0.5 * _tone(2.0)], axis=1)
    sf.write(source, stereo, SAMPLE_RATE)
    path = tmp_path / "talk.wav"
    subprocess.run(
        [ffmpeg, "-loglevel", "error", "-y", "-i", source, "-c:a", "aac", "-f", "mp4", path],
        check=True,
    )
    with pytest.raises(sf.LibsndfileError):
        sf.read(path)  # so the file really goes through the fallback
    loaded, caught = _recorded(lambda: load_waveform(path))
    assert _shown(caught) == []
    data, rate = loaded
    assert rate == SAMPLE_RATE and data.ndim == 2 and data.shape[1] == 2
    assert abs(len(data) - 2 * SAMPLE_RATE) < 0.1 * SAMPLE_RATE  # AAC pads a few frames
    rms = np.sqrt((data**2).mean(axis=0))
    np.testing.assert_allclose(rms, [0.3 / np.sqrt(2), 0.15 / np.sqrt(2)], rtol=0.05)


# ----------------------------------------------------------------------------- the CLI


@pytest.fixture(scope="module")
def agent_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A barely trained agent (one iteration) saved to a folder: enough to call generate."""
    from personalize import Agent, synthetic

    corpus = synthetic.make_corpus(
        0, source_minutes=0.5, target_minutes=0.5, test_minutes=0.5, num_targets=1, cache=False
    )
    path = tmp_path_factory.mktemp("audio-errors") / "agent"
    Agent.pretrain(
        corpus.source.train, iterations=1, seed=0, device="cpu", keep_inputs_minutes=0
    ).save(path)
    yield path


def test_generate_with_a_non_audio_file_prints_one_line(agent_dir: Path, tmp_path: Path) -> None:
    """As a user runs it: a subprocess with Python's default warning filters, no pytest."""
    bad = tmp_path / "talk.wav"
    bad.write_bytes(NOT_AUDIO["png"])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env.pop("PYTHONWARNINGS", None)
    result = subprocess.run(
        [sys.executable, "-m", "personalize.cli", "generate", str(agent_dir),
         "--speaker", "lec_cosmic", "--audio", str(bad), "--out", str(tmp_path / "o.npz")],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert result.returncode == 1, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert lines == [lines[0]] and lines[0].startswith("error: cannot read audio file "), lines
    assert "talk.wav" in lines[0] and "Format not recognised" in lines[0]
    assert "Warning" not in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "o.npz").exists()
