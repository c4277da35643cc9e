"""What the stand-ins for hosted APIs (tests/*_server.py) share: a quiet HTTP server on 127.0.0.1 that
numbers its requests and records each one as a JSON line, and the `main` that prints its port.

A stand-in is started as `python tests/<name>_server.py --record FILE ...` (conftest's `stand_in`
fixture); it prints `PORT <n>` once it listens and closes stdout, so the test can read the port and
then ignore the process until teardown.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


class StandInServer(ThreadingHTTPServer):
    """A threading HTTP server on a free loopback port, with the parsed command line as `options`."""

    def __init__(self, handler: type[BaseHTTPRequestHandler], options: argparse.Namespace) -> None:
        super().__init__(("127.0.0.1", 0), handler)
        self.options = options
        self.lock = threading.Lock()
        self._count = 0

    def number(self) -> int:
        """The next request's number, from 1."""
        with self.lock:
            self._count += 1
            return self._count

    def record(self, entry: dict[str, Any]) -> None:
        """Append `entry` to the record file. Call it before answering: once the client has its
        answer, the test may read the record."""
        with self.lock, open(self.options.record, "a") as out:
            out.write(json.dumps(entry) + "\n")


class StandInHandler(BaseHTTPRequestHandler):
    server: StandInServer

    def log_message(self, format: str, *args: Any) -> None:  # keep the test output quiet
        pass

    def body(self) -> bytes:
        length = int(self.headers.get("content-length", 0))
        return self.rfile.read(length) if length else b""

    def send(
        self, status: int, content_type: str, payload: bytes, headers: dict[str, str] | None = None
    ) -> None:
        self.send_response(status)
        self.send_header("content-type", content_type)
        self.send_header("content-length", str(len(payload)))
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(payload)


def arguments() -> argparse.ArgumentParser:
    """The command line every stand-in takes; a stand-in adds its own options."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--record", required=True, help="JSONL file that gets one line per request")
    return parser


def serve(
    handler: type[StandInHandler],
    parser: argparse.ArgumentParser,
    server: type[StandInServer] = StandInServer,
) -> None:
    """Parse the command line, listen, print `PORT <n>`, close stdout and serve until killed."""
    running = server(handler, parser.parse_args())
    print(f"PORT {running.server_address[1]}", flush=True)
    sys.stdout.close()
    running.serve_forever()
