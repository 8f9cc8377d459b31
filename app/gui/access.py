"""Who may open the viewer: the page's origin, and a token beyond loopback.

Any web page the user opens may try a websocket to ``ws://127.0.0.1:8080``
(browsers allow it) and would then drive every button; beyond loopback,
anyone on the network could. So, as Jupyter does:

* a handshake (websocket or page request) whose ``Origin`` is not the
  viewer's own address is refused with HTTP 403. Own address: the port the
  request arrived on, with ``localhost``, ``127.0.0.1``, ``::1`` or the bound
  address (a wildcard bind: the ``Host`` the browser used, which the token then
  guards); ``--allow-origin URL`` adds more. A client that sends no ``Origin``
  is not a web page (browsers always send it on websockets) and passes this
  test. Without a token, the ``Host`` header must be a loopback name too, so a
  page that rebinds its own DNS name to 127.0.0.1 is refused as well.
* with a token (required when the bound address is not loopback), every
  websocket handshake and page request must carry it, as ``?token=...`` in
  the URL or in the cookie set by a page request that had it.

Why a cookie: viser's client builds its websocket address from the page's
URL with the query string cut off (``getDefaultServerFromUrl`` in its
``App.tsx``), so the token in ``http://HOST:PORT/?token=...`` never reaches the
websocket by itself. The page request that carries the token gets an
``HttpOnly; SameSite=Strict`` cookie, which the browser then sends with the
websocket handshake to the same host (and never with a foreign page's).

State changes only travel over the websocket: viser's HTTP side serves the
client's static files, and websockets' HTTP parser refuses every method but
GET.

The hook: viser builds its server with ``websockets.asyncio.server.serve(...,
process_request=...)`` inside its own thread and offers no option for a
request filter. :func:`start_viser` wraps that one call while the
``ViserServer`` starts (under a lock, and only the call whose handler is
viser's), putting :meth:`AccessPolicy.check` in front of viser's own
``process_request``. Viser stays the server, the check runs in the handshake
before any scene data is sent, and a refused client costs one HTTP response.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
import threading
from dataclasses import dataclass
from http import HTTPStatus
from typing import Any
from urllib.parse import parse_qs, urlsplit

__all__ = ["AccessPolicy", "is_loopback", "start_viser"]

LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})
_WILDCARDS = frozenset({"0.0.0.0", "::", ""})
_start_lock = threading.Lock()


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and loopback IP addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _origin_key(url: str) -> tuple[str, str, int] | None:
    """(scheme, host, port) of an origin URL, or None if it is not http(s)."""
    try:
        parts = urlsplit(url.strip())
        port = parts.port
    except ValueError:
        return None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return None
    return parts.scheme, parts.hostname.lower(), port or (443 if parts.scheme == "https" else 80)


def _host_name(host_header: str) -> str:
    """The host name of a ``Host`` header (``[::1]:8080`` -> ``::1``)."""
    parts = urlsplit("//" + host_header.strip())
    try:
        return (parts.hostname or "").lower()
    except ValueError:
        return ""


@dataclass(frozen=True)
class AccessPolicy:
    """Which requests the viewer answers.

    Attributes
    ----------
    bind_host : str
        The address the server listens on (its own name in ``Origin``).
    token : str or None
        The secret every websocket handshake and page request must carry
        (None: no token).
    allow_origins : tuple of str
        Further origins accepted (``http://host:port``), e.g. a page that embeds the viewer.
    """

    bind_host: str = "127.0.0.1"
    token: str | None = None
    allow_origins: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for url in self.allow_origins:
            if _origin_key(url) is None:
                raise ValueError(
                    f"--allow-origin {url!r} is not an origin (http://host:port or https://host)"
                )
        if self.token is not None and not self.token.strip():
            raise ValueError("--token must not be empty")

    @classmethod
    def for_host(
        cls,
        host: str,
        *,
        token: str | None = None,
        no_token: bool = False,
        allow_origins: tuple[str, ...] = (),
    ) -> AccessPolicy:
        """The policy of ``eigenservo serve --host HOST``: a token is generated beyond loopback.

        ``token`` is used as given; ``no_token`` turns the token off (the caller
        warns); on loopback no token unless one is given.
        """
        if no_token and token is not None:
            raise ValueError("--token and --no-token cannot be used together")
        if token is None and not no_token and not is_loopback(host):
            token = secrets.token_urlsafe(24)
        return cls(bind_host=host, token=token, allow_origins=tuple(allow_origins))

    @staticmethod
    def cookie_name(port: int) -> str:
        """The token cookie of the viewer on ``port`` (cookies do not tell ports apart)."""
        return f"eigenservo_token_{port}"

    def url(self, host: str, port: int) -> str:
        """The address to open in a browser (with the token when there is one)."""
        shown = f"[{host}]" if ":" in host else host
        base = f"http://{shown}:{port}/"
        return f"{base}?token={self.token}" if self.token else base

    # ------------------------------------------------------------------ the check
    def refusal(self, *, path: str, headers: Any, local_port: int) -> str | None:
        """Why a request is refused, or None if it may pass.

        Parameters
        ----------
        path : str
            The request target (``/``, ``/?token=...``).
        headers : Mapping[str, str]
            Its headers (``Origin``, ``Host``, ``Cookie``).
        local_port : int
            The port it arrived on (the viewer's own port).
        """
        hosts = (
            headers.get_all("Host") if hasattr(headers, "get_all") else [headers.get("Host", "")]
        )
        if len(hosts) != 1:
            return "one Host header is needed"
        host_name = _host_name(hosts[0])
        if self.token is None and is_loopback(self.bind_host) and not is_loopback(host_name):
            return f"host {host_name!r} is not this viewer's loopback address"
        origins = headers.get_all("Origin") if hasattr(headers, "get_all") else []
        if len(origins) > 1:
            return "more than one Origin header"
        origin = origins[0] if origins else headers.get("Origin")
        if origin is not None and not self._origin_ok(origin, host_name, local_port):
            return f"origin {origin!r} is not this viewer's address"
        if self.token is not None and not self._token_ok(path, headers, local_port):
            return "a valid token is needed: open the URL printed by `eigenservo serve`"
        return None

    def _origin_ok(self, origin: str, host_name: str, local_port: int) -> bool:
        key = _origin_key(origin)
        if key is None:
            return False
        if key in {_origin_key(u) for u in self.allow_origins}:
            return True
        _scheme, name, port = key
        if port != local_port:
            return False
        own = set(LOOPBACK_NAMES) | {self.bind_host.lower()}
        if self.bind_host in _WILDCARDS:
            own.add(host_name)  # the address the browser used; the token guards it
        return name in own

    def _token_ok(self, path: str, headers: Any, port: int) -> bool:
        assert self.token is not None
        given = self._given_token(path, headers, port)
        return given is not None and hmac.compare_digest(given.encode(), self.token.encode())

    def _given_token(self, path: str, headers: Any, port: int) -> str | None:
        query = parse_qs(urlsplit(path).query)
        if query.get("token"):
            return query["token"][0]
        for raw in headers.get_all("Cookie") if hasattr(headers, "get_all") else []:
            for part in raw.split(";"):
                k, _, v = part.strip().partition("=")
                if k == self.cookie_name(port):
                    return v
        return None

    def set_cookie(self, path: str, port: int) -> str | None:
        """The ``Set-Cookie`` value for a page request whose URL carried the token."""
        if self.token is None:
            return None
        query = parse_qs(urlsplit(path).query)
        if not query.get("token"):
            return None
        return f"{self.cookie_name(port)}={self.token}; HttpOnly; SameSite=Strict; Path=/"


def _guarded(policy: AccessPolicy, process_request: Any) -> Any:
    """``process_request`` for websockets' ``serve``: the policy first, then viser's own."""
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    def check(connection: Any, request: Any) -> Any:
        local_port = int(connection.local_address[1])
        why = policy.refusal(path=request.path, headers=request.headers, local_port=local_port)
        if why is not None:
            body = f"403 Forbidden: {why}\n".encode()
            return Response(
                HTTPStatus.FORBIDDEN,
                "Forbidden",
                Headers(
                    [
                        ("Content-Type", "text/plain; charset=utf-8"),
                        ("Content-Length", str(len(body))),
                    ]
                ),
                body,
            )
        response = process_request(connection, request) if process_request is not None else None
        cookie = policy.set_cookie(request.path, local_port)
        if response is not None and cookie is not None:
            response.headers["Set-Cookie"] = cookie
        return response

    return check


def start_viser(host: str, port: int, policy: AccessPolicy, *, verbose: bool = False) -> Any:
    """A ``viser.ViserServer`` on ``host:port`` whose handshakes pass ``policy`` first.

    Raises
    ------
    OSError
        If it cannot listen.
    RuntimeError
        If viser started its server without the call this hook wraps (another
        viser version): the viewer would be open to every page.
    """
    import viser
    import websockets.asyncio.server as ws_server

    original = ws_server.serve
    wrapped = [0]

    def serve(handler: Any, *args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        if getattr(handler, "__module__", "").startswith("viser."):
            wrapped[0] += 1
            process_request = _guarded(policy, process_request)
        return original(handler, *args, process_request=process_request, **kwargs)

    with _start_lock:
        ws_server.serve = serve  # type: ignore[misc,assignment]
        try:
            server = viser.ViserServer(host=host, port=port, verbose=verbose)
        finally:
            ws_server.serve = original  # type: ignore[misc]
    if not wrapped[0]:
        server.stop()
        raise RuntimeError(
            "viser did not start its server through websockets.asyncio.server.serve; "
            "the origin and token checks could not be installed"
        )
    return server
