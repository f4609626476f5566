"""Viewers without a browser, for the stream tests and the classroom benchmark: raw websocket clients of the
demo that read (and can decode) every frame the server sends, or stop reading altogether."""

from __future__ import annotations

import socket
import threading
import time

import msgspec.msgpack
import viser
import websockets.sync.client
import zstandard

SUBPROTOCOL = f"viser-v{viser.__version__}"
CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (1.3, -0.25, 0.55),
    "fov": 0.9,
    "near": 0.01,
    "far": 100.0,
    "image_height": 600,
    "image_width": 800,
    "look_at": (0.0, 0.0, 0.0),
    "up_direction": (0.0, 0.0, 1.0),
}


def decode(frame: bytes) -> list[tuple[str, int]]:
    """viser's server frame (8 B inner length, 8 B compressed length, zstd msgpack {"messages": ...}, raw
    buffers) as (message kind, bytes) pairs: a kind is the message type (and the updated properties), its bytes
    its binary buffers plus an even share of the rest of the frame."""
    n_inner = int.from_bytes(frame[:8], "little")
    n_comp = int.from_bytes(frame[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(frame[16 : 16 + n_comp], max_output_size=n_inner)
    )
    lengths = inner["binaryBufferLengths"]

    def buffers(obj) -> int:
        if isinstance(obj, dict):
            if "__binary_index" in obj:
                return lengths[obj["__binary_index"]]
            return sum(buffers(v) for v in obj.values())
        if isinstance(obj, (list, tuple)):
            return sum(buffers(v) for v in obj)
        return 0

    msgs = inner["messages"]
    sizes = [buffers(m) for m in msgs]
    share = (len(frame) - sum(sizes)) / max(1, len(msgs))
    kinds = [m["type"] + "".join(f".{k}" for k in m.get("updates", {})) for m in msgs]
    return [(k, round(n + share)) for k, n in zip(kinds, sizes)]


class RawViewer:
    """A websocket client in its own thread that reads every frame and counts its bytes (``decode=True``: also
    bytes per kind of message, ``decode``)."""

    def __init__(self, port: int, decode: bool = False):
        self.frames = 0
        self.bytes = 0
        self.by_type: dict[str, int] = {}
        self._decode = decode
        self._lock = threading.Lock()
        self.ws = websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=30
        )
        self.ws.send(msgspec.msgpack.encode(CAMERA))  # viser counts a client once its camera is known
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for frame in self.ws:
                with self._lock:
                    self.frames += 1
                    self.bytes += len(frame)
                    if self._decode:
                        for kind, n in decode(frame):
                            self.by_type[kind] = self.by_type.get(kind, 0) + n
        except websockets.exceptions.ConnectionClosed:
            pass

    def counts(self) -> tuple[int, int]:
        with self._lock:
            return self.frames, self.bytes

    def close(self) -> None:
        self.ws.close()
        self._thread.join(10)


class StalledViewer:
    """A client that completes the websocket handshake, sends its camera, then never reads again (a tiny receive
    buffer, so the kernel holds little for it)."""

    def __init__(self, port: int):
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.connect(("127.0.0.1", port))
        self.sock.sendall(
            (
                "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError("handshake refused")
            head += chunk
        assert head.startswith(b"HTTP/1.1 101"), head[:100]
        payload = msgspec.msgpack.encode(CAMERA)
        mask = b"\x00\x00\x00\x00"  # a client frame must be masked; a zero mask leaves the payload as is
        self.sock.sendall(bytes([0x82, 0x80 | 126]) + len(payload).to_bytes(2, "big") + mask + payload)

    def close(self) -> None:
        self.sock.close()


def wait_for(cond, timeout: float = 20.0, poll: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(poll)
    return cond()
