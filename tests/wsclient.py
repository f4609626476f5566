"""A raw websocket client of the demo (viser 1.1.1's private protocol, see ``app/guard.py``), for the hostile
tests: client frames are msgpack ``{"type": <message class>, ...fields}``; server frames are 8 B inner length,
8 B compressed length, zstd msgpack ``{"messages": [...]}``, then raw buffers."""

from __future__ import annotations

import threading
import time
from typing import Any

import msgspec
import viser
import zstandard
from websockets.sync.client import connect

from wvc_demo.viser_compat import element_id

CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [0.0, 0.0, 1.0],
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 600,
    "image_width": 800,
    "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}


def decode(frame: bytes) -> list[dict[str, Any]]:
    inner = int.from_bytes(frame[:8], "little")
    clen = int.from_bytes(frame[8:16], "little")
    raw = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + clen], max_output_size=inner)
    return msgspec.msgpack.decode(raw)["messages"]


class Client:
    """One connection; a thread collects the decoded server messages in ``messages``."""

    def __init__(self, port: int, path: str = "/", origin: str | None = None, camera: bool = True, **kw):
        headers = {"Origin": origin} if origin else None
        self.ws = connect(
            f"ws://127.0.0.1:{port}{path}",
            subprotocols=[f"viser-v{viser.__version__}"],
            additional_headers=headers,
            max_size=None,
            open_timeout=20,
            **kw,
        )
        self.messages: list[dict[str, Any]] = []
        self.closed: Exception | None = None
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        if camera:
            self.send(CAMERA)

    def _read(self) -> None:
        try:
            for frame in self.ws:
                if isinstance(frame, bytes):
                    self.messages.extend(decode(frame))
        except Exception as e:
            self.closed = e
            return
        self.closed = EOFError("closed")

    def send(self, msg: dict[str, Any]) -> None:
        self.ws.send(msgspec.msgpack.encode(msg))

    def value(self, handle, value: Any) -> None:
        self.send({"type": "GuiUpdateMessage", "uuid": element_id(handle), "updates": {"value": value}})

    def notes(self) -> list[str]:
        """Titles and bodies of the notifications this client was shown."""
        out = []
        for m in list(self.messages):
            if m.get("type") == "NotificationShowMessage":
                props = m.get("props", {})
                out.append(f"{props.get('title', '')}: {props.get('body', '')}")
        return out

    def wait_note(self, text: str, timeout: float = 15.0) -> str | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            hit = next((n for n in self.notes() if text in n), None)
            if hit is not None:
                return hit
            time.sleep(0.05)
        return None

    def uuid_of(self, label: str) -> str | None:
        """The uuid of the page's element labelled ``label``, from the state the server sent."""
        for m in list(self.messages):
            if m.get("props", {}).get("label") == label and "uuid" in m:
                return m["uuid"]
        return None

    def wait_registered(self, port: int, timeout: float = 60.0, observer: Client | None = None) -> bool:
        """Wait until the server counts this client as connected (viser does at its first camera message; the
        guard drops a control sent before): a text it types into the "KEY=VALUE" box then reaches another page
        (``observer``, or a new connection)."""
        own = observer is None
        observer = Client(port, camera=False) if own else observer
        try:
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                uuid = self.uuid_of("KEY=VALUE")
                if uuid is not None:
                    probe = f"probe {time.monotonic()}"
                    self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": probe}})
                    if observer.wait_message(lambda m, p=probe: m.get("updates", {}).get("value") == p, 0.5):
                        self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": ""}})
                        return True
                else:
                    time.sleep(0.05)
            return False
        finally:
            if own:
                observer.close()

    def wait_message(self, match, timeout: float = 15.0) -> bool:
        """Wait for a server message for which ``match(message)`` is true."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(match(m) for m in list(self.messages)):
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self.ws.close()
        self._thread.join(10)
