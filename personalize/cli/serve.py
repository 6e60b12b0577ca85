"""``personalize serve``: the live-avatar server (needs the ``serve`` extra)."""

from __future__ import annotations

import ipaddress
import socket
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from personalize.cli.inputs import load_agent
from personalize.cli.options import AgentDir, match_audio_option, match_audio_weight
from personalize.cli.output import note
from personalize.errors import ConfigError

if TYPE_CHECKING:
    from personalize.matching import MotionLibrary

LIMITS = "Limits"


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) only reaches this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        try:
            return all(
                ipaddress.ip_address(a[4][0]).is_loopback for a in socket.getaddrinfo(host, None)
            )
        except OSError:
            return False


def motion_libraries(agent, data: Path, audio_weight: float) -> dict[str, MotionLibrary]:
    """A motion library for every served speaker whose train split is in ``data``, with the
    speech term of weight ``audio_weight`` in its cost.

    Speakers without one are served unmatched, with a note; none at all is an error, since
    the operator asked for matching.

    Raises:
        ConfigError: no served speaker has a train split in ``data``.
    """
    from personalize.data.layout import find_split
    from personalize.errors import UnknownSpeakerError
    from personalize.matching import MotionLibrary

    libraries = {}
    for speaker in agent.speakers:
        try:
            train = find_split(data, speaker.name, "train")
        except UnknownSpeakerError:
            train = None
        if train is None:
            note(f"{speaker.name!r} is served unmatched: no {speaker.name}/train in {str(data)!r}")
        else:
            libraries[speaker.name] = MotionLibrary.from_experience(
                train, audio_weight=audio_weight
            )
    if not libraries:
        names = ", ".join(s.name for s in agent.speakers)
        raise ConfigError(
            f"--match-motion {str(data)!r} holds the train data of none of the agent's "
            f"speakers ({names})"
        )
    return libraries


def serve(
    agent_dir: AgentDir,
    host: Annotated[
        str, typer.Option(help="Address to bind; anything but loopback needs --token.")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="TCP port.", min=0, max=65535)] = 8000,
    token: Annotated[
        str | None,
        typer.Option(
            envvar="PERSONALIZE_TOKEN",
            help="Required from clients (?token= or a Bearer header); "
            "mandatory when --host is not loopback.",
        ),
    ] = None,
    max_streams: Annotated[
        int, typer.Option(min=1, help="Concurrent live streams.", rich_help_panel=LIMITS)
    ] = 8,
    max_message_kb: Annotated[
        int,
        typer.Option(min=1, help="Largest WebSocket audio message (KiB).", rich_help_panel=LIMITS),
    ] = 1024,
    max_upload_mb: Annotated[
        int,
        typer.Option(min=1, help="Largest POST /generate upload (MiB).", rich_help_panel=LIMITS),
    ] = 50,
    max_stream_minutes: Annotated[
        float,
        typer.Option(
            min=0.1, help="Longest live stream (minutes of audio).", rich_help_panel=LIMITS
        ),
    ] = 60.0,
    match_motion: Annotated[
        Path | None,
        typer.Option(
            "--match-motion",
            metavar="DATA",
            help="POST /generate snaps each speaker's motion to their own recordings: the train "
            "split of their folder in this data folder or PATS root (docs/usage.md; the live "
            "stream is not matched).",
        ),
    ] = None,
    match_audio: Annotated[float | None, match_audio_option(None)] = None,
) -> None:
    """Serve an agent's speakers live: a web page, a WebSocket stream and HTTP generation."""
    try:
        import uvicorn

        from personalize.server import Limits, create_app
    except ImportError:
        raise ConfigError("serve needs its extra: pip install 'personalize[serve]'") from None
    if not is_loopback(host) and not token:
        raise ConfigError(
            f"--host {host} is reachable from other machines: pass --token (or set "
            "PERSONALIZE_TOKEN) so that only your clients can use the agent"
        )
    limits = Limits(
        max_streams=max_streams,
        max_message_bytes=max_message_kb * 1024,
        max_upload_bytes=max_upload_mb * 1024 * 1024,
        max_stream_seconds=max_stream_minutes * 60,
    )
    audio_weight = match_audio_weight(match_audio, match_motion is not None)
    agent = load_agent(agent_dir)
    libraries = None
    if match_motion is not None:
        libraries = motion_libraries(agent, match_motion, audio_weight)
    app = create_app(agent, token=token, limits=limits, motion_libraries=libraries)
    where = f"http://{host}:{port}/" + (f"?token={token}" if token else "")
    typer.echo(f"serving {agent_dir} on {where} (Ctrl-C stops)", err=True)
    uvicorn.run(
        app,
        host=host,
        port=port,
        log_level="warning",
        ws_max_size=limits.max_message_bytes + 1024,
        limit_concurrency=max_streams + 32,
    )
