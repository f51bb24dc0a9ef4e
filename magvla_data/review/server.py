"""``magvla review``'s web server (aiohttp): the page, its JSON API and the frames, on 127.0.0.1 only.

    GET  /?token=T                         the page (sets an HttpOnly, SameSite=Strict cookie with the token)
    GET  /api/episodes                     ReviewState.rows()
    GET  /api/version                      {"version", "checked"}: the page polls it, refreshes on a change
    GET  /api/episodes/{s}/{i}             the episode's timeline (its row, paths, phases, speed, marks)
    GET  /api/episodes/{s}/{i}/frames/{k}  frame k's JPEG, as recorded
    POST /api/episodes/{s}/{i}/decision    {"action": "reject"|"accept"|"trim"|"switch", ...} -> the new row

Every request needs the token (a cookie or the query for GET; the ``X-Magvla-Token`` header for POST, which no
other page can set), and a ``Host`` of this machine's loopback (a page elsewhere that renamed itself to
127.0.0.1 is refused). Like Jupyter's, the token is random per start and shown only in the URL printed to the
terminal. A bad request or a damaged episode answers ``{"error": "..."}`` (400/404); a bug answers 500 naming
itself, the traceback in the server's log.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import secrets
import socket
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aiohttp import web

from magvla_data.errors import BadInput, ConfigError
from magvla_data.review.state import ReviewError, ReviewState

STATIC = Path(__file__).resolve().parent / "static"
COOKIE = "magvla_review_token"
HEADER = "X-Magvla-Token"
HOST = "127.0.0.1"
SHUTDOWN_S = 1.0  # how long a stopping server waits for requests under way
log = logging.getLogger("magvla.review")

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


@dataclass(frozen=True)
class ReviewServerConfig:
    """Where the review page is served.

    Args:
        port: TCP port on 127.0.0.1 (0: any free port).
    """

    port: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int) or not 0 <= self.port <= 65535:
            raise ConfigError(f"--port must be 0 (any free port) or 1-65535, got {self.port!r}")


def _json_error(status: int, message: str) -> web.Response:
    return web.json_response({"error": message}, status=status)


def make_app(state: ReviewState, token: str, port: Callable[[], int]) -> web.Application:
    """The aiohttp application over ``state``; ``port()`` is the port it listens on (for the Host check)."""

    @web.middleware
    async def guard(request: web.Request, handler: Handler) -> web.StreamResponse:
        allowed = {f"{HOST}:{port()}", f"localhost:{port()}"}
        if request.host not in allowed:
            return _json_error(403, f"the review page answers on {HOST}:{port()} only")
        given = request.headers.get(HEADER) if request.method != "GET" else None
        if request.method == "GET":
            given = request.query.get("token") or request.cookies.get(COOKIE) or request.headers.get(HEADER)
        if not given or not hmac.compare_digest(given.encode(), token.encode()):  # bytes: any text compares
            return _json_error(403, "missing or wrong token: open the URL magvla review printed")
        try:
            return await handler(request)
        except web.HTTPException:
            raise
        except (BadInput, ReviewError) as exc:
            return _json_error(400, str(exc))
        except OSError as exc:
            return _json_error(500, f"{getattr(exc, 'filename', '') or 'the session'}: {exc.strerror or exc}")
        except Exception as exc:  # a bug: say it is one; the traceback goes to the server's log
            log.exception("review: a bug answering %s", request.path)
            return _json_error(500, f"a bug in magvla review ({type(exc).__name__}: {exc}); see the terminal")

    async def off_loop(fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(None, fn, *args)

    def ids(request: web.Request) -> tuple[int, int]:
        try:
            return int(request.match_info["s"]), int(request.match_info["i"])
        except ValueError:
            raise ReviewError("session and episode must be numbers") from None

    async def page(request: web.Request) -> web.StreamResponse:
        response = web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})
        response.set_cookie(COOKIE, token, httponly=True, samesite="Strict", path="/")
        return response

    async def episodes(request: web.Request) -> web.Response:
        return web.json_response(await off_loop(state.rows))

    async def version(request: web.Request) -> web.Response:
        return web.json_response({"version": await off_loop(state.version), "checked": state.checked()})

    async def episode(request: web.Request) -> web.Response:
        return web.json_response(await off_loop(state.timeline, *ids(request)))

    async def frame(request: web.Request) -> web.Response:
        try:
            k = int(request.match_info["k"])
        except ValueError:
            raise ReviewError("a frame number must be a number") from None
        jpeg = await off_loop(state.frame, *ids(request), k)
        return web.Response(body=jpeg, content_type="image/jpeg", headers={"Cache-Control": "private, max-age=60"})

    async def decision(request: web.Request) -> web.Response:
        try:
            body = await request.json()
        except ValueError:
            raise ReviewError("a decision is a JSON object") from None
        if not isinstance(body, dict):
            raise ReviewError("a decision is a JSON object")
        return web.json_response(await off_loop(state.decide, *ids(request), body))

    app = web.Application(middlewares=[guard], client_max_size=64 * 1024)
    app.router.add_get("/", page)
    app.router.add_get("/api/episodes", episodes)
    app.router.add_get("/api/version", version)
    app.router.add_get("/api/episodes/{s}/{i}", episode)
    app.router.add_get("/api/episodes/{s}/{i}/frames/{k}", frame)
    app.router.add_post("/api/episodes/{s}/{i}/decision", decision)
    app.router.add_static("/static/", STATIC)
    return app


class ReviewServer:
    """The review page over ``state``, served from a background thread: ``start``, then ``wait`` (the CLI) or
    ``close`` (or a context manager).
    ``token`` is the secret in the URL (None: a new random one; never a command-line option, which other users of
    the machine could read)."""

    def __init__(self, state: ReviewState, config: ReviewServerConfig | None = None, token: str | None = None) -> None:
        self.state = state
        self.config = config or ReviewServerConfig()
        if token is not None and len(token) < 16:
            raise ConfigError("the review token must be at least 16 characters")
        self.token = token or secrets.token_urlsafe(24)
        self.port = 0
        self._loop = asyncio.new_event_loop()
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None
        self._stopped = threading.Event()

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}/?token={self.token}"

    async def _start(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((HOST, self.config.port))
        except OSError as exc:
            sock.close()
            raise BadInput(
                f"{HOST}:{self.config.port}: cannot listen there ({exc.strerror}); pick another --port"
            ) from None
        self.port = sock.getsockname()[1]
        self._runner = web.AppRunner(make_app(self.state, self.token, lambda: self.port), access_log=None)
        await self._runner.setup()
        # Ctrl-C does not wait for the page's open connections (a browser keeps its polls alive): 1 s, not 60
        await web.SockSite(self._runner, sock, shutdown_timeout=SHUTDOWN_S).start()

    def start(self) -> ReviewServer:
        """Listen now (BadInput when the port is taken) and serve from a background thread, whose event loop is
        the server's own (the caller's thread may run another: Playwright's, a notebook's)."""
        self._thread = threading.Thread(target=self._serve, name="magvla-review", daemon=True)
        self._thread.start()
        try:
            asyncio.run_coroutine_threadsafe(self._start(), self._loop).result(timeout=30)
        except BaseException:
            self.close()
            raise
        return self

    def _serve(self) -> None:
        try:
            self._loop.run_forever()
        finally:
            self._stopped.set()

    def wait(self) -> None:
        """Block until the server stops (Ctrl-C raises KeyboardInterrupt here, in the main thread)."""
        while not self._stopped.wait(0.5):
            pass

    def close(self) -> None:
        """Stop serving (the open connections closed) and stop the state's checker; idempotent."""
        loop = self._loop
        if loop.is_closed():
            return
        if self._thread is not None and not self._stopped.is_set():
            if self._runner is not None:
                asyncio.run_coroutine_threadsafe(self._runner.cleanup(), loop).result(timeout=10)
            loop.call_soon_threadsafe(loop.stop)
            self._stopped.wait(10)
        if not loop.is_running():
            loop.close()
        self.state.close()

    def __enter__(self) -> ReviewServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
