"""The live server's API through FastAPI's TestClient (skipped without the ``serve`` extra)."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the serve extra is not installed: pip install .[serve]")
pytest.importorskip("httpx", reason="the serve extra is not installed: pip install .[serve]")

import soundfile as sf  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from personalize.data.audio import SAMPLE_RATE  # noqa: E402
from personalize.server import Limits, create_app  # noqa: E402


@pytest.fixture(scope="module")
def agent(tiny_agent_session):
    return tiny_agent_session


@pytest.fixture(scope="module")
def speaker(agent) -> str:
    return agent.speakers[0].name


@pytest.fixture(scope="module")
def speech(tiny_corpus) -> np.ndarray:
    wave = tiny_corpus.targets[0].synthesize("test", 0, features=False).wave
    return wave[: 6 * SAMPLE_RATE].astype(np.float32)


@pytest.fixture(scope="module")
def client(agent):
    limits = Limits(max_streams=2, max_message_bytes=64_000, max_upload_bytes=2_000_000)
    with TestClient(create_app(agent, limits=limits)) as c:
        yield c


def _wav(wave: np.ndarray, rate: int = SAMPLE_RATE) -> bytes:
    buffer = io.BytesIO()
    sf.write(buffer, wave, rate, format="WAV", subtype="FLOAT")
    return buffer.getvalue()


def _stream(ws, speech: np.ndarray, chunk: int = 1600) -> tuple[list[dict], dict]:
    frames = []
    for i in range(0, len(speech), chunk):
        ws.send_bytes(speech[i : i + chunk].astype("<f4").tobytes())
    ws.send_text(json.dumps({"type": "end"}))
    while True:
        msg = ws.receive_json()
        if msg["type"] == "frames":
            frames.append(msg)
        elif msg["type"] == "done":
            return frames, msg
        else:
            raise AssertionError(msg)


def test_page_info_and_speakers(client, speaker):
    page = client.get("/")
    assert page.status_code == 200 and "<canvas" in page.text and "/ws/stream" in page.text
    info = client.get("/info").json()
    assert info["fps"] == 15 and 0 < info["lookahead_ms"] <= 100 and len(info["parents"]) == 52
    names = [s["name"] for s in client.get("/speakers").json()]
    assert names == [speaker]


def test_generate_json_and_npz_equal_agent_generate(client, agent, speaker, speech):
    offline = agent.generate(speech, speaker, sample_rate=SAMPLE_RATE)
    files = {"file": ("talk.wav", _wav(speech), "audio/wav")}
    res = client.post("/generate", files=files, data={"speaker": speaker})
    assert res.status_code == 200, res.text
    body = res.json()
    assert body["frames"] == len(offline) and body["fps"] == 15
    assert np.abs(np.array(body["poses"]) - offline).max() < 0.01
    res = client.post("/generate", files=files, data={"speaker": speaker, "format": "npz"})
    assert res.status_code == 200
    archive = np.load(io.BytesIO(res.content))
    np.testing.assert_allclose(archive["poses"], offline, atol=1e-3)
    assert int(archive["fps"]) == 15 and str(archive["speaker"]) == speaker


def test_generate_refusals(client, speaker, speech):
    wav = {"file": ("talk.wav", _wav(speech), "audio/wav")}
    assert client.post("/generate", files=wav, data={"speaker": "nobody"}).status_code == 404
    bad = {"speaker": speaker, "format": "csv"}
    assert client.post("/generate", files=wav, data=bad).status_code == 422
    exe = {"file": ("talk.exe", b"MZ", "application/octet-stream")}
    assert client.post("/generate", files=exe, data={"speaker": speaker}).status_code == 415
    junk = {"file": ("talk.wav", b"RIFF not a wave" * 10, "audio/wav")}
    res = client.post("/generate", files=junk, data={"speaker": speaker})
    assert res.status_code == 422 and "cannot read" in res.json()["detail"]
    big = {"file": ("big.wav", b"\0" * 2_100_000, "audio/wav")}
    assert client.post("/generate", files=big, data={"speaker": speaker}).status_code == 413


def test_websocket_stream_equals_the_python_stream(client, agent, speaker, speech):
    from personalize.streaming import GestureStream

    expected = np.concatenate([*GestureStream.from_agent(agent, speaker).run([speech])])
    with client.websocket_connect("/ws/stream") as ws:
        ws.send_text(json.dumps({"type": "start", "speaker": speaker, "sample_rate": 16000}))
        ready = ws.receive_json()
        assert ready["type"] == "ready" and ready["lookahead_ms"] <= 100
        frames, done = _stream(ws, speech)
    starts = [m["start"] for m in frames]
    assert starts == sorted(starts) and starts[0] == 0
    poses = np.concatenate([np.array(m["poses"]) for m in frames])
    assert done["frames"] == len(poses) == len(expected)
    assert np.abs(poses - expected).max() < 0.06  # 0.1-unit rounding on the wire
    assert all(m["compute_ms"] >= 0 for m in frames)


def test_bad_messages_get_errors_and_the_stream_goes_on(client, speaker, speech):
    with client.websocket_connect("/ws/stream") as ws:
        ws.send_bytes(b"\0" * 8)
        assert ws.receive_json()["code"] == "not_started"
        for text, code in [
            ("not json", "bad_json"),
            (json.dumps({"type": "dance"}), "bad_message"),
            (json.dumps([1, 2]), "bad_message"),
            (json.dumps({"type": "start", "speaker": "nobody"}), "unknown_speaker"),
            (json.dumps({"type": "start", "speaker": speaker, "sample_rate": -5}), "bad_config"),
            (json.dumps({"type": "start", "speaker": speaker, "latency": 3}), "bad_config"),
            (json.dumps({"type": "end"}), "not_started"),
            ("x" * 5000, "too_large"),
        ]:
            ws.send_text(text)
            msg = ws.receive_json()
            assert msg["type"] == "error" and msg["code"] == code, (text[:40], msg)
        ws.send_text(json.dumps({"type": "start", "speaker": speaker}))
        assert ws.receive_json()["type"] == "ready"
        ws.send_bytes(b"\0" * 7)
        assert ws.receive_json()["code"] == "bad_audio"
        ws.send_bytes(np.array([np.nan] * 4, "<f4").tobytes())
        msg = ws.receive_json()
        assert msg["code"] == "bad_audio" and "NaN" in msg["message"]
        ws.send_bytes(b"\0" * 64_004)
        assert ws.receive_json()["code"] == "too_large"
        frames, done = _stream(ws, speech[: 3 * SAMPLE_RATE])  # the stream still works
        assert done["frames"] == 45 and sum(len(m["poses"]) for m in frames) == 45


def test_stream_count_is_bounded(client, speaker):
    with client.websocket_connect("/ws/stream") as a, client.websocket_connect("/ws/stream") as b:
        for ws in (a, b):
            ws.send_text(json.dumps({"type": "start", "speaker": speaker}))
            assert ws.receive_json()["type"] == "ready"
        with client.websocket_connect("/ws/stream") as c:
            assert c.receive_json()["code"] == "busy"
    with client.websocket_connect("/ws/stream") as d:  # freed again
        d.send_text(json.dumps({"type": "start", "speaker": speaker}))
        assert d.receive_json()["type"] == "ready"


def test_token_is_required_when_set(agent, speaker):
    with TestClient(create_app(agent, token="s3cret")) as c:
        assert c.get("/").status_code == 200  # the page itself holds nothing
        assert c.get("/speakers").status_code == 401
        assert c.get("/speakers?token=wrong").status_code == 401
        assert c.get("/speakers?token=s3cret").status_code == 200
        auth = {"Authorization": "Bearer s3cret"}
        assert c.get("/speakers", headers=auth).status_code == 200
        with c.websocket_connect("/ws/stream") as ws:
            assert ws.receive_json()["code"] == "unauthorized"
        with c.websocket_connect("/ws/stream?token=s3cret") as ws:
            ws.send_text(json.dumps({"type": "start", "speaker": speaker}))
            assert ws.receive_json()["type"] == "ready"


def test_serve_command_refuses_a_public_host_without_token(tiny_agent_dir):
    import typer
    from typer.testing import CliRunner

    from personalize.cli.serve import is_loopback, serve

    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.0.2.1")
    app = typer.Typer()
    app.command()(serve)
    result = CliRunner().invoke(app, [str(tiny_agent_dir), "--host", "0.0.0.0"])
    assert result.exit_code != 0
    assert "--token" in str(result.exception) + result.output


@pytest.fixture(scope="module")
def source_data(tiny_corpus, tmp_path_factory):
    """The tiny corpus written as a data folder (the served speaker's train split in it)."""
    from personalize import synthetic

    return synthetic.write_corpus(tiny_corpus, tmp_path_factory.mktemp("serve-data") / "data")


def test_generate_matches_motion_when_given_the_speakers_library(agent, speaker, speech,
                                                                  tiny_corpus):  # fmt: skip
    from personalize.matching import MotionLibrary

    library = MotionLibrary.from_experience(tiny_corpus.source.train)
    assert library.speaker == speaker
    with TestClient(create_app(agent, motion_libraries={speaker: library})) as c:
        assert c.get("/speakers").json()[0]["motion_matching"] is True
        files = {"file": ("talk.wav", _wav(speech), "audio/wav")}
        body = c.post("/generate", files=files, data={"speaker": speaker}).json()
    matched = agent.generate(speech, speaker, sample_rate=SAMPLE_RATE, motion_library=library)
    plain = agent.generate(speech, speaker, sample_rate=SAMPLE_RATE)
    assert body["motion_matching"] == library.summary()
    assert np.abs(np.array(body["poses"]) - matched).max() < 0.01
    assert np.abs(matched - plain).max() > 1.0  # matching changed the output


def test_unmatched_generate_says_so(client, speaker, speech):
    files = {"file": ("talk.wav", _wav(speech), "audio/wav")}
    body = client.post("/generate", files=files, data={"speaker": speaker}).json()
    assert body["motion_matching"] is None
    assert client.get("/speakers").json()[0]["motion_matching"] is False


def test_motion_libraries_of_unknown_or_other_speakers_are_refused(agent, speaker, tiny_corpus):
    from personalize.errors import ConfigError
    from personalize.matching import MotionLibrary

    other = tiny_corpus.targets[0]
    library = MotionLibrary.from_experience(other.train)
    with pytest.raises(ConfigError, match="a speaker the agent lacks"):
        create_app(agent, motion_libraries={other.name: library})
    with pytest.raises(ConfigError, match=f"recordings of '{other.name}', not of '{speaker}'"):
        create_app(agent, motion_libraries={speaker: library})


def test_serve_match_motion_loads_each_speakers_train_split(agent, speaker, source_data,
                                                            tmp_path):  # fmt: skip
    from personalize.cli.serve import motion_libraries
    from personalize.errors import ConfigError

    libraries = motion_libraries(agent, source_data, 0.25)
    assert list(libraries) == [speaker] and libraries[speaker].speaker == speaker
    assert libraries[speaker].audio_weight == 0.25
    with pytest.raises(ConfigError, match="holds the train data of none"):
        motion_libraries(agent, tmp_path, 0.25)
