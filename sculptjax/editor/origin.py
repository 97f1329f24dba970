"""Which web pages may drive the editor (the Origin rule), and the viser server that enforces it.

A server on 127.0.0.1 is reachable from every page open in the user's browser, and a browser
lets any page open a websocket to it. Every such request carries the page's origin
(``scheme://host[:port]``) in its ``Origin`` header, which a page cannot forge. The rule:

- no ``Origin`` header (a script or a test client, not a page): accepted;
- the editor's own page, ``http://H:PORT`` for H in 127.0.0.1, localhost, [::1] and the
  ``--host`` the editor serves on, or an origin given with ``--allow-origin``: accepted;
- anything else (another site, ``null`` from a file or a sandboxed frame, a rebinding DNS name):
  HTTP 403 before the websocket opens, so the page gets neither the scene nor a single event in.

viser has no hook for the handshake. It starts its server with websockets'
``websockets.asyncio.server.serve(..., process_request=...)``; ``start_checked_server`` puts a
subclass of ``serve`` in that module while ``viser.ViserServer`` starts, which places the check in
front of viser's own ``process_request``, and restores it at once. If viser did not go through it
(a future viser), the server is stopped and the editor refuses to serve.
"""

from __future__ import annotations

import http
import ipaddress
import threading
from typing import Callable, FrozenSet, Iterable, Optional
from urllib.parse import urlsplit

from sculptjax.errors import InputError, SculptError

__all__ = ["LOOPBACK_HOSTS", "url_host", "normalise_origin", "editor_origins", "origin_allowed", "start_checked_server"]

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
_WILDCARDS = ("0.0.0.0", "::", "")
_START_LOCK = threading.Lock()  # one server start at a time swaps websockets' serve


def url_host(host: str) -> str:
    """``host`` as it stands in a URL (an IPv6 address in brackets)."""
    try:
        return f"[{host}]" if ipaddress.ip_address(host).version == 6 else host
    except ValueError:
        return host.lower()


def normalise_origin(text: str) -> str:
    """``scheme://host[:port]`` in the form browsers send it (lower case, no default port, no
    slash); InputError for anything that is not an http(s) origin."""
    s = text.strip()
    parts = urlsplit(s)
    try:
        port = parts.port
    except ValueError:
        port = -1
    if parts.scheme.lower() not in ("http", "https") or not parts.hostname or port == -1 \
            or parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise InputError(f"--allow-origin {text!r} is not an origin; give scheme://host[:port], "
                         "e.g. http://192.168.1.4:8080 (no path)")
    scheme = parts.scheme.lower()
    default = {"http": 80, "https": 443}[scheme]
    tail = "" if port in (None, default) else f":{port}"
    return f"{scheme}://{url_host(parts.hostname)}{tail}"


def editor_origins(host: str, port: int, extra: Iterable[str] = ()) -> FrozenSet[str]:
    """The origins of the editor's own page served on ``host:port``, plus ``extra``."""
    hosts = list(LOOPBACK_HOSTS) + ([host] if host not in _WILDCARDS else [])
    own = {normalise_origin(f"http://{url_host(h)}:{port}") for h in hosts}
    return frozenset(own | {normalise_origin(o) for o in extra})


def origin_allowed(origins: Iterable[str], allowed: FrozenSet[str]) -> bool:
    """The Origin rule for the values of a request's Origin headers (none: not from a page)."""
    values = list(origins)
    if not values:
        return True
    if len(values) > 1:
        return False
    try:
        return normalise_origin(values[0]) in allowed
    except InputError:
        return False


def _checking(inner: Optional[Callable], allowed: FrozenSet[str], on_refused: Callable[[str], None]) -> Callable:
    """A websockets ``process_request`` that answers 403 to a foreign Origin, else runs ``inner``."""
    def process_request(connection, request):
        values = request.headers.get_all("Origin")
        if not origin_allowed(values, allowed):
            on_refused(", ".join(values))
            return connection.respond(http.HTTPStatus.FORBIDDEN,
                                      "this editor accepts connections from its own page only\n")
        return None if inner is None else inner(connection, request)
    return process_request


def start_checked_server(host: str, port: int, allowed: FrozenSet[str],
                         on_refused: Callable[[str], None] = lambda origin: None):
    """``viser.ViserServer(host, port)`` whose every HTTP and websocket request passes the Origin
    rule; ``on_refused(origin)`` runs (in the server's thread) for each refused request."""
    import viser
    import websockets.asyncio.server as ws_server

    original = ws_server.serve
    installed = []

    class CheckedServe(original):
        def __init__(self, handler, *args, process_request=None, **kwargs):
            super().__init__(handler, *args, process_request=_checking(process_request, allowed, on_refused),
                             **kwargs)
            installed.append(True)

    with _START_LOCK:
        ws_server.serve = CheckedServe
        try:
            server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            ws_server.serve = original
    if not installed:
        server.stop()
        raise SculptError(f"viser {viser.__version__} did not start its server through websockets' serve, so "
                          "the editor cannot check which page connects; install viser>=1.1,<2")
    return server
