"""GestureStream: streamed frames against offline generation, seams, rates, chunks, bad input."""

from __future__ import annotations

import librosa
import numpy as np
import pytest

from personalize.data.audio import SAMPLE_RATE
from personalize.errors import AudioError, ConfigError, UnknownSpeakerError
from personalize.streaming import GestureStream

OFFLINE_TOLERANCE = 1e-2
"""Pose units (a shoulder is 167): the ``offline`` preset's frames match ``Agent.generate``
up to float rounding of different batch sizes (about 2e-4 observed)."""

LIVE_STEADY_Z_TOLERANCE = 0.75
"""Mean absolute difference, in z-units, of ``live`` frames to offline frames past the first
window (0.3-0.5 observed; a z-unit is one standard deviation of a pose coordinate)."""

SEAM_RATIO = 1.5
"""Bound on mean joint speed across chunk boundaries over mean joint speed inside chunks."""


@pytest.fixture(scope="module")
def agent(tiny_agent_session):
    return tiny_agent_session


@pytest.fixture(scope="module")
def speaker(agent) -> str:
    return agent.registry.names()[0]


def _speech(corpus, seconds: float, i: int = 0) -> np.ndarray:
    clip = corpus.targets[i].synthesize("test", 0, features=False).wave
    reps = int(np.ceil(seconds * SAMPLE_RATE / len(clip)))
    return np.tile(clip, reps)[: int(seconds * SAMPLE_RATE)].astype(np.float32)


def _stream(stream: GestureStream, wave: np.ndarray, chunk: int) -> list[np.ndarray]:
    """The frames of each push (empty ones included) and of close, in order."""
    outs = [stream.push(wave[i : i + chunk]) for i in range(0, len(wave), chunk)]
    return outs + [stream.close()]


@pytest.fixture(scope="module")
def speech(tiny_corpus) -> np.ndarray:
    return _speech(tiny_corpus, 12.0)


@pytest.mark.parametrize("chunk", [1600, 777, 40_000])
def test_offline_preset_equals_generate(agent, speaker, speech, chunk):
    offline = agent.generate(speech, speaker, sample_rate=SAMPLE_RATE)
    stream = GestureStream.from_agent(agent, speaker, latency="offline")
    streamed = np.concatenate(_stream(stream, speech, chunk))
    assert streamed.shape == offline.shape
    assert np.abs(streamed - offline).max() < OFFLINE_TOLERANCE


def test_live_frames_do_not_depend_on_chunking_and_stay_near_offline(agent, speaker, speech):
    offline = agent.generate(speech, speaker, sample_rate=SAMPLE_RATE, normalized=True)
    runs = []
    for chunk in (1600, 4097):
        stream = GestureStream.from_agent(agent, speaker, normalized=True)
        runs.append(np.concatenate(_stream(stream, speech, chunk)))
    assert runs[0].shape == offline.shape
    assert np.abs(runs[0] - runs[1]).max() < 1e-3
    steady = slice(64, None)
    assert np.abs(runs[0][steady] - offline[steady]).mean() < LIVE_STEADY_Z_TOLERANCE


@pytest.mark.parametrize("latency", ["live", "offline"])
def test_no_seams_at_chunk_boundaries(agent, speaker, tiny_corpus, latency):
    """On 40 s streamed in 0.5 s chunks, the mean joint speed between the last frame of one
    push and the first of the next is at most SEAM_RATIO times the mean inside pushes."""
    wave = _speech(tiny_corpus, 40.0, i=1)
    outs = _stream(GestureStream.from_agent(agent, speaker, latency=latency), wave, 8000)
    poses = np.concatenate(outs)
    speed = np.linalg.norm(np.diff(poses, axis=0), axis=-1).mean(axis=-1)  # (T-1,)
    boundary = np.zeros(len(poses) - 1, bool)
    ends = np.cumsum([len(o) for o in outs])[:-1]
    boundary[ends[(ends > 0) & (ends < len(poses))] - 1] = True
    assert boundary.sum() >= 5
    assert speed[boundary].mean() <= SEAM_RATIO * speed[~boundary].mean()


@pytest.mark.parametrize("rate", [8000, 22_050, 44_100, 48_000])
def test_any_sample_rate_matches_offline(agent, speaker, speech, rate):
    wave = librosa.resample(speech[: 8 * SAMPLE_RATE], orig_sr=SAMPLE_RATE, target_sr=rate)
    wave = wave.astype(np.float32)
    offline = agent.generate(wave, speaker, sample_rate=rate)
    stream = GestureStream.from_agent(agent, speaker, sample_rate=rate, latency="offline")
    streamed = np.concatenate(_stream(stream, wave, 1234))
    assert streamed.shape == offline.shape
    assert np.abs(streamed - offline).max() < OFFLINE_TOLERANCE


def test_stereo_chunks_are_averaged_like_offline(agent, speaker, speech):
    wave = np.stack([speech[:80_000], 0.5 * speech[:80_000]], axis=1)
    offline = agent.generate(wave, speaker, sample_rate=SAMPLE_RATE)
    stream = GestureStream.from_agent(agent, speaker, latency="offline")
    streamed = np.concatenate(_stream(stream, wave, 3000))
    assert np.abs(streamed - offline).max() < OFFLINE_TOLERANCE


def test_live_frames_arrive_within_the_stated_lookahead(agent, speaker, speech):
    stream = GestureStream.from_agent(agent, speaker)
    assert stream.lookahead_s <= 0.1
    for i in range(0, 6 * SAMPLE_RATE, 1600):
        stream.push(speech[i : i + 1600])
        heard = stream.seconds_received
        # every frame that ends lookahead_s before the audio heard so far is out
        assert stream.frames_emitted >= int((heard - stream.lookahead_s) * 15)
    assert GestureStream.from_agent(agent, speaker, latency="offline").lookahead_s < 4.3


def test_adapter_speakers_stream_through_their_adapter(tiny_agent, tiny_corpus, speech):
    target = tiny_corpus.targets[1]
    tiny_agent.learn_speaker(target.name, target.train.subset(minutes=1), strategy="adapter",
                             iterations=12)  # fmt: skip
    assert target.name in tiny_agent.adapters
    wave = speech[: 6 * SAMPLE_RATE]
    offline = tiny_agent.generate(wave, target.name, sample_rate=SAMPLE_RATE)
    source = tiny_agent.generate(wave, tiny_agent.speakers[0].name, sample_rate=SAMPLE_RATE)
    stream = GestureStream.from_agent(tiny_agent, target.name, latency="offline")
    streamed = np.concatenate(_stream(stream, wave, 1600))
    assert np.abs(streamed - offline).max() < OFFLINE_TOLERANCE
    assert np.abs(streamed - source).max() > 1.0  # it is the adapter's output, not the source


def test_short_and_empty_streams(agent, speaker, speech):
    stream = GestureStream.from_agent(agent, speaker)
    assert stream.close().shape == (0, 52, 2)
    short = speech[:16_000]  # 1 s: less than one window
    offline = agent.generate(short, speaker, sample_rate=SAMPLE_RATE)
    stream = GestureStream.from_agent(agent, speaker, latency="offline")
    streamed = np.concatenate(_stream(stream, short, 500))
    assert streamed.shape == offline.shape == (15, 52, 2)
    assert np.abs(streamed - offline).max() < OFFLINE_TOLERANCE


@pytest.mark.parametrize(
    ("chunk", "match"),
    [
        (np.array([0.0, np.nan], np.float32), "NaN"),
        (np.array([0.0, np.inf], np.float32), "NaN"),
        (np.zeros(10, np.int16), "float32.*int16"),
        (np.zeros(10, np.float64), "float32"),
        (np.zeros((4, 4, 4), np.float32), "shape"),
        (np.zeros((10, 40), np.float32), "shape"),
        ([0.0, 0.1], "numpy array"),
    ],
)
def test_bad_chunks_are_audio_errors_and_the_stream_goes_on(agent, speaker, speech, chunk, match):
    stream = GestureStream.from_agent(agent, speaker)
    stream.push(speech[:8000])
    with pytest.raises(AudioError, match=match):
        stream.push(chunk)
    stream.push(speech[8000:80_000])
    assert stream.frames_emitted > 0


def test_channel_changes_closed_streams_and_bad_settings(agent, speaker, speech):
    stream = GestureStream.from_agent(agent, speaker)
    stream.push(np.zeros((100, 2), np.float32))
    with pytest.raises(AudioError, match="channel"):
        stream.push(speech[:100])
    stream.close()
    with pytest.raises(ConfigError, match="closed"):
        stream.push(speech[:100])
    with pytest.raises(UnknownSpeakerError):
        GestureStream.from_agent(agent, "nobody")
    for bad in (dict(latency="instant"), dict(hop=3, fade=2), dict(sample_rate=0),
                dict(sample_rate=16_000.0), dict(fade=65)):  # fmt: skip
        with pytest.raises(ConfigError):
            GestureStream.from_agent(agent, speaker, **bad)
