"""`oryon app`: a small local web server (standard library only) for the browser demo.

Routes: ``GET /`` the page, ``GET /static/NAME`` its script and style (shipped in the package, nothing
from a CDN), ``GET /example/NAME`` the bundled example's files (previews), ``GET /api/defaults`` the
example's prompt and the default settings, ``POST /api/estimate`` one run (JSON in, JSON out, see
`oryon.app.service`). Bad input answers 400 with ``{"error": "one line"}``; an unexpected failure
answers 500 with a one-line message (the traceback goes to the server's log, not to the page), and the
server keeps serving.
"""
from __future__ import annotations

import json
import sys
import traceback
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path

from oryon.demo import example_dir
from oryon.errors import OryonInputError

MAX_REQUEST_BYTES = 96 * 1024 * 1024  # two RGB-D views base64-encoded; far above any sane upload
STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8", ".png": "image/png", ".json": "application/json"}


def static_dir() -> Path:
    return Path(str(resources.files("oryon") / "app" / "static"))


def _file_in(folder: Path, name: str) -> Path | None:
    """folder/name when it is a plain file directly inside folder (no '..', no sub-folders)."""
    if not name or "/" in name or "\\" in name or name.startswith("."):
        return None
    path = folder / name
    return path if path.is_file() else None


class DemoHandler(BaseHTTPRequestHandler):
    server_version = "oryon-app"
    service = None  # DemoService, set by make_server
    quiet = False

    def log_message(self, fmt, *args):
        if not self.quiet:
            sys.stderr.write("oryon app: " + fmt % args + "\n")

    def _send(self, status: int, body: bytes, content_type: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def do_GET(self):
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            return self._file(static_dir() / "index.html")
        if path == "/api/defaults":
            return self._json(HTTPStatus.OK, self.service.example_defaults())
        for prefix, folder in (("/static/", static_dir()), ("/example/", example_dir())):
            if path.startswith(prefix):
                return self._file(_file_in(folder, path[len(prefix):]))
        self._json(HTTPStatus.NOT_FOUND, {"error": f"no such page: {path}"})

    def _file(self, path: Path | None) -> None:
        if path is None:
            return self._json(HTTPStatus.NOT_FOUND, {"error": "no such file"})
        self._send(HTTPStatus.OK, path.read_bytes(), STATIC_TYPES.get(path.suffix, "application/octet-stream"))

    def do_POST(self):
        if self.path != "/api/estimate":
            return self._json(HTTPStatus.NOT_FOUND, {"error": f"no such endpoint: {self.path}"})
        try:
            length = int(self.headers.get("Content-Length") or 0)
            if length > MAX_REQUEST_BYTES:
                raise OryonInputError(f"the upload is too large ({length / 2**20:.0f} MB > "
                                      f"{MAX_REQUEST_BYTES / 2**20:.0f} MB)")
            try:
                payload = json.loads(self.rfile.read(length) or b"null")
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise OryonInputError("the request is not JSON") from None
            self._json(HTTPStatus.OK, self.service.estimate(payload))
        except OryonInputError as e:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(e)})
        except Exception as e:  # keep serving; the page gets one line, the log the traceback
            traceback.print_exc(file=sys.stderr)
            first = (str(e).splitlines() or [""])[0][:300]
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"internal error ({type(e).__name__}): {first}"})


def make_server(host: str = "127.0.0.1", port: int = 7860, service=None, quiet: bool = False) -> ThreadingHTTPServer:
    """A ready server (not yet serving); port 0 picks a free one (see `server.server_address`)."""
    from oryon.app.service import DemoService

    handler = type("BoundDemoHandler", (DemoHandler,), {"service": service or DemoService(), "quiet": quiet})
    try:
        server = ThreadingHTTPServer((host, port), handler)
    except OSError as e:
        raise OryonInputError(f"cannot listen on {host}:{port}: {e.strerror or e}") from None
    server.daemon_threads = True
    return server


def serve(host: str = "127.0.0.1", port: int = 7860, preload: str | None = "lite") -> None:
    """Serve until Ctrl-C. `preload`: model loaded before the first request (None: on first use).
    The port is taken first, so a busy port fails before the model loads."""
    from oryon.app.service import DemoService

    service = DemoService()
    server = make_server(host, port, service)
    try:
        if preload:
            from oryon.config import PipelineConfig

            cfg = PipelineConfig()
            cfg.model = preload
            service.cache.get(cfg)
        h, p = server.server_address[:2]
        print(f"oryon app: open http://{h}:{p}/ (Ctrl-C stops)", flush=True)
        server.serve_forever()
    finally:
        server.server_close()
