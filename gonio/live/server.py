"""The live page's HTTP interface: starlette on uvicorn, bound to loopback unless told otherwise.

Routes (every one needs the per-run token, `?token=` or the `X-Gonio-Token` header):

    GET  /                 the page (static/index.html, with the token filled in)
    GET  /static/FILE      the page's script and style (starlette StaticFiles: no escape from
                           the folder, `..` and symlinks out are refused)
    GET  /api/state        JSON: angle_deg, target_deg, moving, limits_deg, exposure_s, gain,
                           saturated_fraction, black_fraction, histogram, window, radiance, frame
    GET  /api/frame.png    the latest frame with the overlay (window outline, saturated pixels)
    POST /api/move         {"angle_deg": 30} or {"step_deg": -5}: moves the stage
    POST /api/camera       {"exposure_s": 0.01, "gain": 1.0}: sets exposure and gain

Access checks (`Guard`, before any route), in this order:
1. Host header: one of the names this server answers to (127.0.0.1, localhost, [::1] and, with
   a non-loopback bind, the bound address) with its port, else 421: a page on another site that
   rebinds its DNS name to 127.0.0.1 sends its own name and is refused.
2. Token: compared in constant time; missing 401, wrong 403.
3. A state change (POST) takes the token only from the header (a link or a form cannot set it),
   must carry `Content-Type: application/json`, and when the browser names an `Origin` (or a
   `Sec-Fetch-Site`), it must be this server's own origin (or same-origin): else 403.
Every response says `Cache-Control: no-store`, `Referrer-Policy: no-referrer` (the token in the
URL never leaks), `X-Content-Type-Options: nosniff` and a Content-Security-Policy allowing this
origin only.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import math
import secrets
import socket
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

STATIC = Path(__file__).resolve().parent / "static"
TOKEN_HEADER = "x-gonio-token"
SECURITY_HEADERS = [
    (b"cache-control", b"no-store"),
    (b"referrer-policy", b"no-referrer"),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"content-security-policy",
     b"default-src 'self'; img-src 'self'; style-src 'self'; script-src 'self'; frame-ancestors 'none'"),
]


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and 'localhost'."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _host_port(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def allowed_hosts(host: str, port: int) -> set[str]:
    """Host header values (name:port) this server answers to."""
    names = {"127.0.0.1", "localhost", "::1"}
    if not is_loopback(host):
        if host in ("0.0.0.0", "::"):
            hostname = socket.gethostname()
            names.add(hostname)
            try:
                names.update(socket.gethostbyname_ex(hostname)[2])
            except OSError:
                pass
        else:
            names.add(host)
    else:
        names.add(host)
    return {_host_port(n, port) for n in names}


class Guard:
    """ASGI middleware applying the access checks of the module docstring to every request."""

    def __init__(self, app: Any, token: str, hosts: set[str]) -> None:
        self.app = app
        self.token = token.encode()
        self.hosts = {h.lower() for h in hosts}
        self.origins = {f"http://{h}" for h in self.hosts}

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        refusal = self.check(scope["method"], headers, scope.get("query_string", b""))
        if refusal is not None:
            status, message = refusal
            await _send_json(send, status, {"error": message})
            return

        async def send_secure(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *SECURITY_HEADERS]}
            await send(message)

        await self.app(scope, receive, send_secure)

    def check(self, method: str, headers: dict[str, str], query: bytes) -> tuple[int, str] | None:
        """(status, reason) of a refusal, or None when the request may pass."""
        if headers.get("host", "").lower() not in self.hosts:
            return 421, "unknown Host header (this server answers to its own address only)"
        header_token = headers.get(TOKEN_HEADER, "")
        query_tokens = parse_qs(query.decode("latin-1")).get("token", [])
        given = header_token or (query_tokens[0] if query_tokens else "")
        if not given:
            return 401, "access token required (?token= or the X-Gonio-Token header)"
        if not hmac.compare_digest(given.encode(), self.token):
            return 403, "wrong access token"
        if method not in ("GET", "HEAD"):
            if not hmac.compare_digest(header_token.encode(), self.token):
                return 403, "a state change needs the token in the X-Gonio-Token header"
            origin = headers.get("origin")
            if origin is not None and origin.lower() not in self.origins:
                return 403, f"cross-origin request refused (Origin {origin})"
            site = headers.get("sec-fetch-site")
            if site is not None and site not in ("same-origin", "none"):
                return 403, f"cross-site request refused (Sec-Fetch-Site {site})"
            if headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
                return 415, "a state change needs Content-Type: application/json"
        return None


async def _send_json(send: Any, status: int, body: dict[str, Any]) -> None:
    data = json.dumps(body).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(data)).encode()), *SECURITY_HEADERS]})
    await send({"type": "http.response.body", "body": data})


def _number(body: dict[str, Any], key: str) -> float:
    value = body.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{key}: a finite number is required, got {value!r}")
    return float(value)


def build_app(live: Any, token: str, hosts: set[str]) -> Any:
    """The starlette application around a `LiveRig`, wrapped in `Guard`."""
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.requests import Request
    from starlette.responses import HTMLResponse, JSONResponse, Response
    from starlette.routing import Mount, Route
    from starlette.staticfiles import StaticFiles

    from rig.protocols import RigError

    page = (STATIC / "index.html").read_text(encoding="utf-8").replace("{{TOKEN}}", token)

    async def index(request: Request) -> Response:
        return HTMLResponse(page)

    async def state(request: Request) -> Response:
        return JSONResponse(live.snapshot()[0])

    async def frame(request: Request) -> Response:
        png = live.snapshot()[1]
        if not png:
            return JSONResponse({"error": "no frame yet"}, status_code=503)
        return Response(png, media_type="image/png")

    async def body_of(request: Request) -> dict[str, Any]:
        try:
            body = json.loads(await request.body())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ValueError("the body is not JSON") from None
        if not isinstance(body, dict):
            raise ValueError("the body must be a JSON object")
        return body

    async def command(request: Request, action: Any) -> Response:
        try:
            result = await run_in_threadpool(action, await body_of(request))
        except ValueError as exc:
            return JSONResponse({"error": str(exc)}, status_code=400)
        except RigError as exc:
            status = 400 if exc.kind == "out-of-range" else 503
            return JSONResponse({"error": str(exc), "kind": exc.kind}, status_code=status)
        return JSONResponse({"ok": True, **result})

    def do_move(body: dict[str, Any]) -> dict[str, Any]:
        if "angle_deg" in body:
            return {"target_deg": live.move(_number(body, "angle_deg"))}
        if "step_deg" in body:
            return {"target_deg": live.step(_number(body, "step_deg"))}
        raise ValueError("give angle_deg (go to) or step_deg (step by)")

    def do_camera(body: dict[str, Any]) -> dict[str, Any]:
        snap = live.snapshot()[0]
        exposure = _number(body, "exposure_s") if "exposure_s" in body else snap.get("exposure_s")
        gain = _number(body, "gain") if "gain" in body else snap.get("gain")
        if exposure is None or gain is None:
            raise ValueError("give exposure_s and gain")
        live.configure(float(exposure), float(gain))
        return {"exposure_s": exposure, "gain": gain}

    async def move(request: Request) -> Response:
        return await command(request, do_move)

    async def camera(request: Request) -> Response:
        return await command(request, do_camera)

    routes = [
        Route("/", index, methods=["GET"]),
        Route("/api/state", state, methods=["GET"]),
        Route("/api/frame.png", frame, methods=["GET"]),
        Route("/api/move", move, methods=["POST"]),
        Route("/api/camera", camera, methods=["POST"]),
        Mount("/static", app=StaticFiles(directory=STATIC, follow_symlink=False), name="static"),
    ]
    return Guard(Starlette(routes=routes), token, hosts)


def new_token() -> str:
    """A per-run access token (256 random bits, URL-safe)."""
    return secrets.token_urlsafe(32)


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on host:port (port 0: any free port); OSError if taken."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(f"--host {host} --port {port}: cannot listen ({exc.strerror or exc})") from None
    sock.listen(64)
    sock.set_inheritable(True)
    return sock


class LiveServer:
    """A `LiveRig` served on a bound socket; `url` carries the token."""

    def __init__(self, live: Any, host: str = "127.0.0.1", port: int = 8765, token: str | None = None
                 ) -> None:
        import uvicorn

        self.live = live
        self.token = token or new_token()
        self.sock = bind(host, port)
        self.host = host
        self.port = int(self.sock.getsockname()[1])
        self.app = build_app(live, self.token, allowed_hosts(host, self.port))
        config = uvicorn.Config(self.app, log_level="warning", access_log=False, lifespan="off",
                                server_header=False, timeout_graceful_shutdown=2)
        self.server = uvicorn.Server(config)

    @property
    def url(self) -> str:
        """http://HOST:PORT/?token=... (a wildcard bind shows 127.0.0.1)."""
        shown = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{_host_port(shown, self.port)}/?token={self.token}"

    def serve(self) -> None:
        """Serve until Ctrl-C (uvicorn's signal handling) or `stop()`."""
        self.server.run(sockets=[self.sock])

    def stop(self) -> None:
        """Ask the server to finish (from another thread)."""
        self.server.should_exit = True
