"""``personalize serve``: live avatars over HTTP and WebSocket (needs the ``serve`` extra).

:func:`create_app` builds the FastAPI app; :mod:`personalize.server.protocol` documents the
WebSocket messages; ``static/index.html`` is the page the app serves.
"""

from __future__ import annotations

from personalize.server.app import create_app
from personalize.server.protocol import Limits

__all__ = ["Limits", "create_app"]
