"""Viewers without a browser, for the stream tests and the classroom benchmark: raw websocket clients of the
demo that read (and can decode) every frame the server sends, or stop reading altogether."""

from __future__ import annotations

import selectors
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


class _RawSocket:
    """A websocket client over a plain socket: the handshake and the camera message; ``_frames`` cuts what was read
    into (opcode, payload) frames and counts their data ``bytes`` (what the server counts as sent), ``_send`` sends
    one (masked, with a zero mask: the payload goes as it is)."""

    def __init__(self, port: int, rcvbuf: int | None = None):
        self.sock = socket.socket()
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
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
        self._send(0x2, msgspec.msgpack.encode(CAMERA))
        self._buf = bytearray()
        self.bytes = 0

    def _send(self, opcode: int, payload: bytes) -> None:
        n = len(payload)
        size = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + n.to_bytes(2, "big")
        self.sock.sendall(bytes([0x80 | opcode]) + size + b"\x00\x00\x00\x00" + payload)

    def _frames(self, data: bytes) -> list[tuple[int, bytes]]:
        """The whole server frames (unmasked) that ``data`` completes; pings are answered here."""
        buf = self._buf
        buf += data
        out, pos = [], 0
        while len(buf) - pos >= 2:
            n, off = buf[pos + 1] & 0x7F, pos + 2
            if n == 126:
                n, off = int.from_bytes(buf[pos + 2 : pos + 4], "big"), pos + 4
            elif n == 127:
                n, off = int.from_bytes(buf[pos + 2 : pos + 10], "big"), pos + 10
            if len(buf) < off + n:
                break
            opcode, payload = buf[pos] & 0x0F, bytes(buf[off : off + n])
            pos = off + n
            if opcode == 0x9:
                self._send(0xA, payload)
            elif opcode < 0x8:
                self.bytes += n
            out.append((opcode, payload))
        del buf[:pos]
        return out


class StalledViewer(_RawSocket):
    """A client that reads nothing (a tiny receive buffer, so the kernel holds little for it) unless
    ``read_slowly`` runs it as a viewer on a slow link."""

    def __init__(self, port: int):
        super().__init__(port, rcvbuf=4096)
        self.lags: list[float] = []  # per frame read: now - the server's timestampSec (same process, same clock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def read_slowly(self, bytes_per_s: float) -> None:
        """From now on read at most ``bytes_per_s`` (in 20 ms slices), answer pings, note each frame's lag."""
        self._thread = threading.Thread(target=self._run, args=(bytes_per_s,), daemon=True)
        self._thread.start()

    def _run(self, bytes_per_s: float) -> None:
        slice_s = 0.02
        t_next = time.perf_counter()
        try:
            while not self._stop.is_set():
                for opcode, payload in self._frames(self.sock.recv(max(1, int(bytes_per_s * slice_s)))):
                    if opcode == 0x2:
                        n_comp = int.from_bytes(payload[8:16], "little")
                        inner = zstandard.ZstdDecompressor().decompress(
                            payload[16 : 16 + n_comp], max_output_size=int.from_bytes(payload[:8], "little")
                        )
                        self.lags.append(time.perf_counter() - msgspec.msgpack.decode(inner)["timestampSec"])
                t_next += slice_s
                time.sleep(max(0.0, t_next - time.perf_counter()))
        except OSError:
            pass

    def close(self) -> None:
        self._stop.set()
        self.sock.close()
        if self._thread is not None:
            self._thread.join(10)


class ReadingViewers:
    """N clients that read every frame as soon as it comes and discard it, all in one thread (a selector over
    plain sockets; pings answered): a classroom's viewers, at a small share of this machine's CPU, which in a
    classroom would be the students' own."""

    def __init__(self, port: int, n: int):
        self.viewers = [_RawSocket(port) for _ in range(n)]
        self.frames = [0] * n
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for i, v in enumerate(self.viewers):
            v.sock.setblocking(False)
            sel.register(v.sock, selectors.EVENT_READ, i)
        while not self._stop.is_set():
            for key, _ in sel.select(0.1):
                v = self.viewers[key.data]
                try:
                    data = v.sock.recv(1 << 18)
                except BlockingIOError:
                    continue
                if not data:
                    sel.unregister(v.sock)
                    continue
                with self._lock:
                    self.frames[key.data] += sum(op == 0x2 for op, _ in v._frames(data))
        sel.close()

    def counts(self) -> list[tuple[int, int]]:
        """Per viewer: (binary frames, bytes) so far."""
        with self._lock:
            return [(f, v.bytes) for f, v in zip(self.frames, self.viewers)]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10)
        for v in self.viewers:
            v.sock.close()


def wait_for(cond, timeout: float = 20.0, poll: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(poll)
    return cond()


def main(argv: list[str]) -> None:
    """``python -m tests.viewers PORT N SETTLE_S SECONDS``: N reading viewers; after SETTLE_S, count SECONDS; print
    each viewer's kB/s and frames/s as JSON (the classroom benchmark runs this in its own process)."""
    import json

    port, n, settle_s, seconds = int(argv[0]), int(argv[1]), float(argv[2]), float(argv[3])
    viewers = ReadingViewers(port, n)
    time.sleep(settle_s)
    c0, t0 = viewers.counts(), time.perf_counter()
    time.sleep(seconds)
    c1, t1 = viewers.counts(), time.perf_counter()
    viewers.close()
    dt = t1 - t0
    print(
        json.dumps(
            {
                "kB_per_s": [round((b[1] - a[1]) / dt / 1e3, 1) for a, b in zip(c0, c1)],
                "frames_per_s": [round((b[0] - a[0]) / dt, 1) for a, b in zip(c0, c1)],
            }
        )
    )


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
