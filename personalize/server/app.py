"""The ASGI app of ``personalize serve``: speakers, offline generation, live streams, a page.

Endpoints:

- ``GET /``: the live page (pick a speaker, upload a recording or use the microphone, watch
  the skeleton gesture in sync with the audio, latency shown);
- ``GET /info``: fps, the live lookahead, the limits, the skeleton;
- ``GET /speakers``: the agent's speakers;
- ``POST /generate``: an uploaded audio file → poses as JSON or a ``.npz``, snapped to the
  speaker's own recorded motion when the app was given a motion library for the speaker
  (:mod:`personalize.matching`; the live stream does not match);
- ``WS /ws/stream``: the live protocol of :mod:`personalize.server.protocol`.

When the app has a token, every endpoint but the page needs it, as ``?token=`` or an
``Authorization: Bearer`` header. CPU work (features, the generator) runs in worker threads
so that the event loop keeps serving other sockets while one stream computes.
"""

# No ``from __future__ import annotations`` here: FastAPI reads the endpoints' annotations
# (Request, WebSocket, UploadFile), which are imported inside create_app, at definition time.

import asyncio
import contextlib
import hmac
import json
import logging
import tempfile
import time
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from personalize.data.poses import FPS, PARENTS, save_poses_file
from personalize.errors import ConfigError, PersonalizeError, UnknownSpeakerError
from personalize.matching import MotionLibrary
from personalize.server.protocol import (
    CLOSE_BUSY,
    CLOSE_POLICY,
    PROTOCOL_VERSION,
    Limits,
    decode_pcm,
    error,
    frames_message,
)
from personalize.streaming import LATENCY_PRESETS, GestureStream

log = logging.getLogger(__name__)

UPLOAD_SUFFIXES = {".wav", ".flac", ".ogg", ".mp3", ".m4a", ".webm", ".opus", ".aiff", ".aif"}
"""File types ``POST /generate`` accepts (decoded by soundfile, else by audioread's installed
decoders, as :func:`personalize.data.audio.load_waveform` does)."""


def _page() -> str:
    return resources.files("personalize.server").joinpath("static/index.html").read_text("utf-8")


def create_app(
    agent: Any,
    *,
    token: str | None = None,
    limits: Limits | None = None,
    motion_libraries: Mapping[str, MotionLibrary] | None = None,
):
    """Build the FastAPI app serving ``agent`` (an :class:`~personalize.Agent`).

    Args:
        agent: the agent whose speakers are served (read-only: nothing is learned).
        token: when set, required by every endpoint but the page.
        limits: message, upload, stream-count and stream-length caps.
        motion_libraries: per speaker, the recordings that ``POST /generate`` snaps the
            generated motion to (:func:`personalize.matching.match_motion`); speakers without
            one get the generator's output.

    Raises:
        ConfigError: if FastAPI is not installed (``pip install personalize[serve]``), or a
            motion library names a speaker the agent does not have, or holds another
            speaker's recordings.
    """
    try:
        from fastapi import FastAPI, File, Form, HTTPException, Request, UploadFile, WebSocket
        from fastapi.responses import HTMLResponse, JSONResponse, Response
        from starlette.concurrency import run_in_threadpool
        from starlette.websockets import WebSocketDisconnect, WebSocketState
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ConfigError("the server needs its extra: pip install 'personalize[serve]'") from exc

    limits = limits or Limits()
    libraries = dict(motion_libraries or {})
    for name, library in libraries.items():
        if name not in agent.registry:
            raise ConfigError(f"a motion library is given for {name!r}, a speaker the agent lacks")
        library.check_speaker(name)
    app = FastAPI(title="personalize live avatars", version=str(PROTOCOL_VERSION))
    app.state.agent, app.state.limits, app.state.streams = agent, limits, 0
    # Warm up: the first generator calls of a process are slow (allocations, kernel choice);
    # without this the first client's stream starts behind and has to catch up.
    warm = GestureStream.from_agent(agent, agent.speakers[0].name)
    warm.push(np.random.default_rng(0).normal(0, 0.05, 16_000).astype(np.float32))
    lookahead_ms = round(warm.lookahead_s * 1000, 1)

    def authorized(query_token: str | None, header: str | None) -> bool:
        if token is None:
            return True
        given = query_token or ""
        if header and header.lower().startswith("bearer "):
            given = header[7:].strip()
        return hmac.compare_digest(given.encode(), token.encode())

    def require_token(request: Request) -> None:
        if not authorized(request.query_params.get("token"), request.headers.get("authorization")):
            raise HTTPException(401, "a token is required: add ?token=... or a Bearer header")

    def speakers() -> list[dict[str, Any]]:
        return [
            {
                "name": s.name,
                "strategy": s.strategy,
                "adapter": s.name in agent.adapters,
                "data_seconds": s.data_seconds,
                "motion_matching": s.name in libraries,
            }
            for s in agent.speakers
        ]

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def page() -> str:
        return _page()

    @app.get("/info")
    def info(request: Request) -> dict[str, Any]:
        require_token(request)
        return {
            "protocol": PROTOCOL_VERSION,
            "fps": FPS,
            "lookahead_ms": lookahead_ms,
            "latency_presets": list(LATENCY_PRESETS),
            "parents": list(PARENTS),
            "limits": limits.__dict__,
            "streams": app.state.streams,
        }

    @app.get("/speakers")
    def get_speakers(request: Request) -> list[dict[str, Any]]:
        require_token(request)
        return speakers()

    @app.post("/generate")
    async def generate(
        request: Request,
        file: UploadFile = File(...),
        speaker: str = Form(...),
        format: str = Form("json"),
    ) -> Response:
        require_token(request)
        if format not in ("json", "npz"):
            raise HTTPException(422, f"format must be json or npz, got {format!r}")
        if speaker not in agent.registry:
            raise HTTPException(404, f"unknown speaker {speaker!r}; GET /speakers lists them")
        library = libraries.get(speaker)
        suffix = Path(file.filename or "audio.wav").suffix.lower() or ".wav"
        if suffix not in UPLOAD_SUFFIXES:
            raise HTTPException(415, f"unsupported file type {suffix!r}; use wav, flac, ogg or mp3")
        with tempfile.TemporaryDirectory(prefix="personalize-upload-") as tmp:
            path = Path(tmp) / f"upload{suffix}"
            size = 0
            with path.open("wb") as out:
                while chunk := await file.read(1 << 16):
                    size += len(chunk)
                    if size > limits.max_upload_bytes:
                        raise HTTPException(413, f"upload over {limits.max_upload_bytes} bytes")
                    out.write(chunk)
            try:
                poses = await run_in_threadpool(
                    agent.generate, path, speaker, motion_library=library
                )
            except PersonalizeError as exc:
                raise HTTPException(422, str(exc)) from None
            if format == "npz":
                npz = save_poses_file(Path(tmp) / "poses.npz", poses, speaker=speaker)
                return Response(
                    npz.read_bytes(),
                    media_type="application/octet-stream",
                    headers={"Content-Disposition": 'attachment; filename="poses.npz"'},
                )
        return JSONResponse(
            {"speaker": speaker, "fps": FPS, "frames": len(poses),
             "motion_matching": None if library is None else
                 library.summary(),
             "poses": np.round(poses.astype(np.float64), 2).tolist()}
        )  # fmt: skip

    @app.websocket("/ws/stream")
    async def stream_socket(ws: WebSocket) -> None:
        await ws.accept()
        if not authorized(ws.query_params.get("token"), ws.headers.get("authorization")):
            await ws.send_json(error("unauthorized", "a token is required: add ?token=..."))
            await ws.close(CLOSE_POLICY)
            return
        if app.state.streams >= limits.max_streams:
            await ws.send_json(error("busy", f"the server has {limits.max_streams} streams"))
            await ws.close(CLOSE_BUSY)
            return
        app.state.streams += 1
        try:
            await _serve_socket(ws)
        except WebSocketDisconnect:
            pass
        except Exception as exc:  # noqa: BLE001 - one socket's failure must not reach the server
            # A client that left while its frames were computed makes the next send fail.
            gone = ws.client_state == WebSocketState.DISCONNECTED or (
                isinstance(exc, RuntimeError) and "websocket.close" in str(exc)
            )
            if not gone:
                log.exception("live stream failed")
                with contextlib.suppress(Exception):
                    await ws.send_json(error("internal", "the server failed on this stream"))
                    await ws.close(1011)
        finally:
            app.state.streams -= 1

    async def _serve_socket(ws: WebSocket) -> None:
        stream: GestureStream | None = None
        lock = asyncio.Lock()  # one message computed at a time per socket, in order
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            data, text = message.get("bytes"), message.get("text")
            if data is not None:
                if stream is None:
                    await ws.send_json(error("not_started", 'send {"type": "start"} first'))
                    continue
                if len(data) > limits.max_message_bytes:
                    await ws.send_json(
                        error(
                            "too_large",
                            f"audio messages are at most {limits.max_message_bytes} bytes",
                        )
                    )
                    continue
                try:
                    wave = decode_pcm(data)
                except ValueError as exc:
                    await ws.send_json(error("bad_audio", str(exc)))
                    continue
                if (
                    stream.seconds_received + len(wave) / stream.sample_rate
                    > limits.max_stream_seconds
                ):
                    await ws.send_json(
                        error("too_long", f"streams end after {limits.max_stream_seconds:g} s")
                    )
                    await ws.close(CLOSE_POLICY)
                    return
                start = stream.frames_emitted
                began = time.perf_counter()
                try:
                    async with lock:
                        poses = await run_in_threadpool(stream.push, wave)
                except PersonalizeError as exc:
                    await ws.send_json(error("bad_audio", str(exc)))
                    continue
                if len(poses):
                    ms = (time.perf_counter() - began) * 1000
                    await ws.send_text(frames_message(start, poses, stream.seconds_received, ms))
                continue
            if text is None:
                continue
            if len(text) > limits.max_text_bytes:
                await ws.send_json(
                    error("too_large", f"JSON messages are at most {limits.max_text_bytes} bytes")
                )
                continue
            try:
                msg = json.loads(text)
            except ValueError:
                await ws.send_json(error("bad_json", "a text message must be JSON"))
                continue
            kind = msg.get("type") if isinstance(msg, dict) else None
            if kind == "start":
                try:
                    stream = _open(msg)
                except UnknownSpeakerError as exc:
                    await ws.send_json(error("unknown_speaker", str(exc)))
                    continue
                except (PersonalizeError, TypeError, ValueError) as exc:
                    await ws.send_json(error("bad_config", str(exc)))
                    continue
                await ws.send_json(
                    {
                        "type": "ready",
                        "speaker": msg["speaker"],
                        "fps": FPS,
                        "sample_rate": stream.sample_rate,
                        "latency": msg.get("latency", "live"),
                        "lookahead_ms": round(stream.lookahead_s * 1000, 1),
                        "parents": list(PARENTS),
                        "max_message_bytes": limits.max_message_bytes,
                    }
                )
            elif kind == "end":
                if stream is None:
                    await ws.send_json(error("not_started", "no stream to end"))
                    continue
                start, began = stream.frames_emitted, time.perf_counter()
                async with lock:
                    poses = await run_in_threadpool(stream.close)
                if len(poses):
                    ms = (time.perf_counter() - began) * 1000
                    await ws.send_text(frames_message(start, poses, stream.seconds_received, ms))
                await ws.send_json(
                    {
                        "type": "done",
                        "frames": stream.frames_emitted,
                        "audio_s": stream.seconds_received,
                    }
                )
                stream = None
            else:
                await ws.send_json(error("bad_message", f"unknown message type {kind!r}"))

    def _open(msg: dict[str, Any]) -> GestureStream:
        speaker = msg.get("speaker")
        if not isinstance(speaker, str):
            raise ConfigError('"start" needs "speaker": a name from GET /speakers')
        rate = msg.get("sample_rate", 16_000)
        latency = msg.get("latency", "live")
        if not isinstance(latency, str):
            raise ConfigError('"latency" must be "live" or "offline"')
        return GestureStream.from_agent(agent, speaker, sample_rate=rate, latency=latency)

    return app
