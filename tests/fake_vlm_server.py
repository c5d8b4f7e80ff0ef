"""A small OpenAI-compatible chat server for the annotation tests and benchmark.

It answers ``POST /v1/chat/completions`` from the oracle: the tests write each step's identity
and oracle score into the top-left pixels of its frames (:func:`stamp`), and the server reads
them back from the two PNG images of a request. Faults are injected deterministically per
(first step, second step, view): a 429 or a 500 or a slow reply on the first attempt, or a
malformed (unparseable) answer on every attempt. Every request received is logged with its model.

Besides the oracle answers (mode ``good``), :attr:`ServerState.mode` makes the whole server behave like
a model or a server that goes wrong: ``chatty`` answers in a sentence ("Image 2 is more interesting
because ..."), ``protocol-fault`` replies HTTP 200 with a body that is no usable chat completion (see
:data:`PROTOCOL_FAULTS`), ``huge`` pads each answer to :attr:`ServerState.huge_chars` characters, ``slow``
waits :attr:`ServerState.slow_s` before every reply; ``refusing`` (``FakeVLMServer(refuse_s=...)``)
refuses connections for a while before it listens. The mode may change while it runs.

Run standalone (the benchmark does): ``python tests/fake_vlm_server.py --latency 1``; it prints
its port on the first line of stdout.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import threading
import time
import zlib
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
from PIL import Image


def stamp(frame: np.ndarray, uid: int, score: float, view: int = 0) -> np.ndarray:
    """Write step ``uid`` (< 65536), oracle ``score`` (0..2.55) and view number into a frame's pixels."""
    frame = frame.copy()
    frame[0, 0] = (uid % 256, uid // 256, view)
    frame[0, 1] = (int(round(score * 100)), 0, 0)
    return frame


def read_stamp(frame: np.ndarray) -> tuple[int, float, int]:
    """(uid, score, view) written by :func:`stamp`."""
    uid = int(frame[0, 0, 0]) + 256 * int(frame[0, 0, 1])
    return uid, frame[0, 1, 0] / 100.0, int(frame[0, 0, 2])


@dataclass
class Faults:
    """Shares of (first, second, view) keys that get each fault."""

    rate_429: float = 0.0
    rate_500: float = 0.0
    rate_slow: float = 0.0
    rate_malformed: float = 0.0
    rate_protocol: float = 0.0  # a 200 with no usable chat completion (PROTOCOL_FAULTS), on every attempt
    slow_s: float = 2.0

    def kind(self, key: tuple[int, int, int]) -> str | None:
        """The fault of a key: a stable hash in [0, 1) against the cumulative shares."""
        u = zlib.crc32(repr(key).encode()) / 2**32
        for name, rate in (("429", self.rate_429), ("500", self.rate_500), ("slow", self.rate_slow),
                           ("malformed", self.rate_malformed), ("protocol", self.rate_protocol)):
            if u < rate:
                return name
            u -= rate
        return None


#: The bodies of mode ``protocol-fault``, one per request in turn: HTTP 200 but nothing to read an answer from.
PROTOCOL_FAULTS = (
    b'{"id": "chatcmpl-fake", "object": "chat.completion", "choices": []}',
    b'{"id": "chatcmpl-fake", "object": "chat.completion", "choices": [{"index": 0, "finish_reason": "length",'
    b' "message": {"role": "assistant", "content": null}}]}',
    b'{"status": "ok", "result": "1"}',
)
CHATTY = "Image 2 is more interesting because the robot is holding an object, while in image 1 it is idle."
MODES = ("good", "chatty", "protocol-fault", "huge", "slow")


@dataclass
class ServerState:
    """The server's settings and its log of requests."""

    faults: Faults = field(default_factory=Faults)
    mode: str = "good"  # one of MODES (module docstring)
    huge_chars: int = 1_000_000
    slow_s: float = 2.0
    latency: float = 0.0
    echo_key: bool = False  # every 200 reply echoes the API key, whole and without its sk- prefix
    malformed_context: bool = False  # the context question gets a 200 whose body is not valid JSON
    log: list[dict] = field(default_factory=list)
    attempts: dict[tuple[int, int, int], int] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    busy: int = 0  # requests being handled now (a slow reply the client gave up on is still one)

    def wait_idle(self, timeout: float = 30.0) -> None:
        """Wait until no request is being handled, e.g. before counting the log: a slow reply whose
        client timed out is logged when its handler finishes, which may be after the job returned."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                if self.busy == 0:
                    return
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.busy} request(s) still being handled after {timeout} s")
            time.sleep(0.01)

    def answered_keys(self) -> list[tuple[int, int, int]]:
        """Keys of the requests that got a 200 reply."""
        with self.lock:
            return [tuple(r["key"]) for r in self.log if r["status"] == 200]


def _images(body: dict) -> list[np.ndarray]:
    images = []
    for message in body.get("messages", []):
        content = message.get("content")
        if not isinstance(content, list):
            continue
        for part in content:
            if part.get("type") == "image_url":
                data = part["image_url"]["url"].split(",", 1)[1]
                images.append(np.asarray(Image.open(io.BytesIO(base64.b64decode(data))).convert("RGB")))
    return images


def _oracle_answer(first: float, second: float) -> str:
    if abs(first - second) < 1e-6:
        return "2"
    return "0" if first > second else "1"


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    disable_nagle_algorithm = True  # headers and body go in two writes; do not wait for an ACK
    server: FakeVLMServer

    def log_message(self, *args) -> None:
        pass

    def do_POST(self) -> None:
        state = self.server.state
        with state.lock:
            state.busy += 1
        try:
            self._handle_post()
        finally:
            with state.lock:
                state.busy -= 1

    def _handle_post(self) -> None:
        length = int(self.headers.get("Content-Length", 0))
        raw = self.rfile.read(length)
        if len(raw) < length:  # the client hung up mid-request (a cancelled job closes its connections)
            return
        body = json.loads(raw)
        state = self.server.state
        if not self.path.endswith("/chat/completions"):
            return self._send(404, {"error": {"message": "not found"}})
        api_key = self.headers.get("Authorization", "").removeprefix("Bearer ")
        if api_key.startswith(("reject-me", "sk-reject")):  # echoes the key, as some servers do
            return self._send(401, {"error": {"message": f"Incorrect API key provided: {api_key}"}})
        images = _images(body)
        echo = f"(your key: Bearer {api_key}, i.e. {api_key.removeprefix('sk-')})\n" if state.echo_key else ""
        if len(images) < 2:  # a context question: a free-text reply
            if state.malformed_context:
                self._log((-1, -1, -1), 200, body)
                return self._send_raw(200, b'{"id": "chatcmpl-fake", "choices": [{"index": 0, "mess')
            return self._reply(body, echo + "A simulated environment. Interesting: interactions with objects.",
                               key=(-1, -1, -1))
        (uid1, score1, view), (uid2, score2, _) = read_stamp(images[-2]), read_stamp(images[-1])
        key = (uid1, uid2, view)
        with state.lock:
            attempt = state.attempts.get(key, 0) + 1
            state.attempts[key] = attempt
        fault = state.faults.kind(key)
        if state.latency:
            time.sleep(state.latency)
        if state.mode == "slow":
            time.sleep(state.slow_s)
        if state.mode == "protocol-fault" or fault == "protocol":
            self._log(key, 200, body)
            return self._send_raw(200, PROTOCOL_FAULTS[(len(state.log) - 1) % len(PROTOCOL_FAULTS)])
        if fault in ("429", "500") and attempt == 1:
            status = int(fault)
            self._log(key, status, body)
            return self._send(status, {"error": {"message": f"injected {fault}"}}, {"Retry-After": "0"})
        if fault == "slow" and attempt == 1:
            time.sleep(state.faults.slow_s)
        text = "Hmm, image 1 vs image 2: hard to say." if fault == "malformed" else _oracle_answer(score1, score2)
        if state.mode == "chatty":
            text = CHATTY
        elif state.mode == "huge":
            text = "x" * max(state.huge_chars - 10, 0) + f"\nAnswer: {text}"
        self._reply(body, f"{echo}Answer: {text}" if echo else text, key)

    def _reply(self, body: dict, text: str, key: tuple[int, int, int]) -> None:
        self._log(key, 200, body)
        self._send(200, {
            "id": "chatcmpl-fake", "object": "chat.completion", "created": int(time.time()),
            "model": body.get("model", "fake"),
            "choices": [{"index": 0, "finish_reason": "stop",
                         "message": {"role": "assistant", "content": text}}],
            "usage": {"prompt_tokens": 100 + len(json.dumps(body)) // 1000, "completion_tokens": 1,
                      "total_tokens": 101 + len(json.dumps(body)) // 1000},
        })

    def _log(self, key: tuple[int, int, int], status: int, body: dict) -> None:
        with self.server.state.lock:
            self.server.state.log.append({"key": key, "status": status, "time": time.time(),
                                          "model": body.get("model")})

    def _send(self, status: int, payload: dict, headers: dict | None = None) -> None:
        self._send_raw(status, json.dumps(payload).encode(), headers)

    def _send_raw(self, status: int, data: bytes, headers: dict | None = None) -> None:
        try:
            self.send_response(status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            for name, value in (headers or {}).items():
                self.send_header(name, value)
            self.end_headers()
            self.wfile.write(data)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the client gave up (its timeout was shorter than an injected slow reply)


class FakeVLMServer(ThreadingHTTPServer):
    """The server on 127.0.0.1 with an ephemeral port; ``base_url`` is for the openai client."""

    daemon_threads = True
    request_queue_size = 1024

    def __init__(self, state: ServerState | None = None, refuse_s: float = 0.0):
        super().__init__(("127.0.0.1", 0), _Handler, bind_and_activate=False)
        self.server_bind()
        self.refuse_s = refuse_s  # mode refusing: connections are refused for this long after start()
        if not refuse_s:
            self.server_activate()
        self.state = state or ServerState()
        self.errors: list[str] = []  # exceptions in request handlers (see handle_error)
        self._thread: threading.Thread | None = None

    def handle_error(self, request, client_address) -> None:
        """Keep a handler's exception in :attr:`errors` instead of printing it.

        The server runs in the test's process, so a printed traceback would land in the stderr the tests
        read for sensei's own output. Clients that hang up (a job cancelled mid-request resets its
        connections, at any point of a request) are expected in these tests; a test that wants a clean
        server asserts ``srv.errors == []``.
        """
        import sys

        err = sys.exc_info()[1]
        self.errors.append(f"{type(err).__name__}: {err}")

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/v1"

    def start(self) -> FakeVLMServer:
        """Serve in a thread; with ``refuse_s`` (mode ``refusing``) the port is bound at once but only
        listened on after that many seconds, so connections to it are refused until then."""
        def serve() -> None:
            if self.refuse_s:
                time.sleep(self.refuse_s)
                self.server_activate()
            self.serve_forever()

        self._thread = threading.Thread(target=serve, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.shutdown()
        self.server_close()


def make_run(run_dir, *, episodes: int = 4, episode_len: int = 25, chunk_len: int = 50,
             views: tuple[str, ...] = ("main",), size: int = 16, frame_every: int = 1,
             scores: tuple[float, ...] = (0.0, 0.5, 1.0), seed: int = 0,
             tiles: bool = False) -> dict[str, tuple[int, float]]:
    """Write a synthetic collected run (one stream) with stamped random frames; ref -> (uid, score).

    Step uid = its global index; ``vector[0]`` (the item flag) is 1 when the score is the highest.
    Frames are pixel noise, or with ``tiles`` random 8x8-pixel tiles (game-like, compress as PNG).
    """
    from sensei.data.chunks import StepRef, save_chunk

    rng = np.random.default_rng(seed)
    total = episodes * episode_len
    step_in_episode = np.arange(total) % episode_len
    episode_ids = 1000 + np.arange(total) // episode_len
    oracle = rng.choice(np.asarray(scores, np.float32), size=total)
    refs = {}
    for seq, start in enumerate(range(0, total, chunk_len)):
        idx = np.arange(start, min(start + chunk_len, total))
        mask = (idx % frame_every) == 0
        chunk = {
            "image": rng.integers(0, 256, (len(idx), 64, 64, 3), dtype=np.uint8),
            "action": np.zeros((len(idx), 3), np.float32),
            "reward": np.zeros(len(idx), np.float32),
            "is_first": step_in_episode[idx] == 0,
            "is_last": step_in_episode[idx] == episode_len - 1,
            "is_terminal": np.zeros(len(idx), bool),
            "episode": episode_ids[idx].astype(np.int64),
            "step": step_in_episode[idx].astype(np.int32),
            "oracle_score": oracle[idx],
            "vector": (oracle[idx] >= max(scores)).astype(np.float32)[:, None],
            "frame_mask": mask,
        }
        for v, view in enumerate(views):
            cell = 8 if tiles else 1
            frames = rng.integers(0, 256, (int(mask.sum()), size // cell, size // cell, 3), dtype=np.uint8)
            frames = frames.repeat(cell, axis=1).repeat(cell, axis=2)
            chunk[f"frames/{view}"] = np.stack([stamp(f, int(uid), float(oracle[uid]), v)
                                                for f, uid in zip(frames, idx[mask])]) if mask.any() else frames
        rel = f"replay/stream0/{seq:06d}.npz"
        save_chunk(Path(run_dir) / rel, chunk)
        for i in np.flatnonzero(mask):
            refs[str(StepRef(rel, int(i)))] = (int(idx[i]), float(oracle[idx[i]]))
    return refs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--latency", type=float, default=0.0, help="seconds before each reply")
    args = parser.parse_args()
    server = FakeVLMServer(ServerState(latency=args.latency))
    print(server.server_address[1], flush=True)
    server.serve_forever()


if __name__ == "__main__":
    main()
