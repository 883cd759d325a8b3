"""The TCP listener every simulated server opens (AI-deck, motion capture, QTM)."""

from __future__ import annotations

import socket


def tcp_listener(host: str, port: int, backlog: int) -> socket.socket:
    """A listening TCP socket on `(host, port)` (port 0: a free one), address reuse on; closed again if the bind
    fails (the `OSError` propagates)."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        listener.bind((host, port))
    except OSError:
        listener.close()
        raise
    listener.listen(backlog)
    return listener
