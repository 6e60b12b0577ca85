"""``personalize serve``: the live-avatar server (needs the ``serve`` extra)."""

from __future__ import annotations

import ipaddress
import socket
from typing import Annotated

import typer

from personalize.cli.inputs import load_agent
from personalize.cli.options import AgentDir
from personalize.errors import ConfigError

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
    app = create_app(load_agent(agent_dir), token=token, limits=limits)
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
