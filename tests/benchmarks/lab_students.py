"""Raw websocket students of a lab (``wvc-demo --lab``), for ``tests.benchmarks.measure lab``: each opens a session of
its own (``/s/<id>/``), reads every frame it is sent, and sets its k_p every ``CHANGE_EVERY_S`` (alternately two
stable values), as a student turning a knob now and then.

    python -m tests.benchmarks.lab_students PORT N SETTLE_S SECONDS

prints, as JSON, each student's kB/s and frames/s over SECONDS after SETTLE_S, and the changes it sent."""

from __future__ import annotations

import json
import sys
import threading
import time

import msgspec
import viser
from websockets.sync.client import connect

from tests.wsclient import CAMERA, decode

K_P = "k_p (motion scale)"
CHANGE_EVERY_S = 3.0
VALUES = (0.45, 0.5)


class Student:
    def __init__(self, port: int, i: int, n: int):
        self.i, self.n = i, n
        self.ws = connect(
            f"ws://127.0.0.1:{port}/s/bench-student-{i:03d}/",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            open_timeout=60,
        )
        self.ws.send(msgspec.msgpack.encode(CAMERA))
        self.uuid: str | None = None
        self.bytes = self.frames = self.changes = 0
        self.closed = False
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            for frame in self.ws:
                if not isinstance(frame, bytes):
                    continue
                self.bytes += len(frame)
                self.frames += 1
                if self.uuid is None:  # its panel's k_p input, from the state it is sent first
                    for m in decode(frame):
                        if m.get("props", {}).get("label") == K_P and "uuid" in m:
                            self.uuid = m["uuid"]
        except Exception:
            pass
        self.closed = True

    def turn(self, k: int) -> None:
        """Set its k_p to the k-th of ``VALUES`` (in turn)."""
        if self.uuid is not None and not self.closed:
            msg = {"type": "GuiUpdateMessage", "uuid": self.uuid, "updates": {"value": VALUES[k % 2]}}
            self.ws.send(msgspec.msgpack.encode(msg))
            self.changes += 1

    def close(self) -> None:
        self.ws.close()


def main(argv: list[str]) -> None:
    port, n, settle, seconds = int(argv[0]), int(argv[1]), float(argv[2]), float(argv[3])
    students = [Student(port, i, n) for i in range(n)]
    t_start = time.monotonic()
    done = threading.Event()

    def turns() -> None:  # each student at its own phase of CHANGE_EVERY_S, until the window is over
        due = [t_start + (s.i / n) * CHANGE_EVERY_S for s in students]
        while not done.is_set():
            now = time.monotonic()
            for j, s in enumerate(students):
                if now >= due[j]:
                    s.turn(s.changes)
                    due[j] += CHANGE_EVERY_S
            done.wait(max(0.0, min(due) - time.monotonic()))

    turner = threading.Thread(target=turns, daemon=True)
    turner.start()
    # the window opens once every student has its panel (its k_p found), at least ``settle`` s after they connected
    end = t_start + 120.0
    while not all(s.uuid is not None or s.closed for s in students) and time.monotonic() < end:
        done.wait(0.05)
    done.wait(max(0.0, t_start + settle - time.monotonic()))
    b0 = [s.bytes for s in students]
    f0 = [s.frames for s in students]
    t0 = time.monotonic()
    done.wait(seconds)  # the measured window itself (``done`` is set only after it)
    dt = time.monotonic() - t0
    out = {
        "kB_per_s": [round((s.bytes - b) / dt / 1e3, 1) for s, b in zip(students, b0)],
        "frames_per_s": [round((s.frames - f) / dt, 1) for s, f in zip(students, f0)],
        "changes": [s.changes for s in students],
        "found_k_p": sum(s.uuid is not None for s in students),
        "closed": sum(s.closed for s in students),
    }
    done.set()
    turner.join(5)
    for s in students:
        s.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:])
