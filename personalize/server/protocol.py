"""The live WebSocket protocol (``/ws/stream``): message types, limits and their encodings.

One WebSocket carries one stream of one speaker:

client → server
    ``{"type": "start", "speaker": NAME, "sample_rate": HZ, "latency": "live"|"offline"}``
        first message: opens the stream (``sample_rate`` default 16000, ``latency`` "live").
    binary message
        raw little-endian float32 mono PCM at ``sample_rate``, any length up to the message
        cap; its samples follow the previous message's.
    ``{"type": "end"}``
        end of speech: the server sends the remaining frames, then ``done``; the client may
        ``start`` a new stream on the same socket afterwards.

server → client
    ``{"type": "ready", "speaker", "fps", "lookahead_ms", "sample_rate", "latency", "parents",
    "max_message_bytes"}``
        the stream is open; ``parents`` is the skeleton (parent joint of each of the 52
        joints, -1 for the root) to draw the poses with.
    ``{"type": "frames", "start": I, "poses": [[[x, y] × 52] × n], "audio_s": S,
    "compute_ms": C}``
        pose frames ``I … I+n-1`` (15 fps, neck-relative pose units, y down, shoulder width
        167) decided by the last message; ``audio_s`` is the audio received so far and
        ``compute_ms`` the server's time for that message.
    ``{"type": "done", "frames": N, "audio_s": S}``
        the stream ended after N frames.
    ``{"type": "error", "code": CODE, "message": TEXT}``
        a bad message (``bad_json``, ``bad_message``, ``bad_audio``, ``too_large``,
        ``not_started``, ``unknown_speaker``, ``bad_config``): the socket stays open and the
        stream (if any) goes on. Refusals close the socket after the error: ``unauthorized``
        (close code 1008), ``busy`` (too many streams, 1013), ``too_long`` (1008).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

PROTOCOL_VERSION = 1

CLOSE_POLICY = 1008
"""WebSocket close code for a refused token or a stream over its length limit."""
CLOSE_BUSY = 1013
"""WebSocket close code "try again later": the server has its maximum of streams."""


@dataclass(frozen=True)
class Limits:
    """What one server accepts (defaults suit a laptop serving a few live avatars)."""

    max_streams: int = 8
    """Concurrent WebSocket streams; one more is refused with ``busy``."""
    max_message_bytes: int = 1 << 20
    """Largest binary audio message (1 MiB: 5.5 s of 48-kHz float32)."""
    max_text_bytes: int = 4096
    """Largest JSON message."""
    max_upload_bytes: int = 50 << 20
    """Largest ``POST /generate`` upload (50 MiB)."""
    max_stream_seconds: float = 3600.0
    """Longest stream in seconds of audio."""


def error(code: str, message: str) -> dict[str, Any]:
    """An ``error`` message."""
    return {"type": "error", "code": code, "message": message}


def frames_message(start: int, poses: np.ndarray, audio_s: float, compute_ms: float) -> str:
    """A ``frames`` message as JSON text (coordinates rounded to 0.1 pose unit)."""
    rounded = np.round(poses.astype(np.float64), 1).tolist()
    return json.dumps(
        {
            "type": "frames",
            "start": int(start),
            "poses": rounded,
            "audio_s": round(audio_s, 4),
            "compute_ms": round(compute_ms, 2),
        },
        separators=(",", ":"),
    )


def decode_pcm(data: bytes) -> np.ndarray:
    """A binary message's samples: little-endian float32 (a byte count not divisible by 4 is
    an error the caller reports)."""
    if len(data) % 4:
        raise ValueError(
            f"a binary message holds float32 samples; {len(data)} bytes is not a multiple of 4"
        )
    return np.frombuffer(data, dtype="<f4").astype(np.float32)
