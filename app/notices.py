"""Lasting notifications kept by client, so that they can be taken down together.

viser's notifications are per client, and one without ``auto_close_seconds`` stays up until its page closes it. The
demo's red "Unstable … press Reset" is such a one: shown when a run diverges, it must not stay up through a lesson's
later, stable steps, nor after the run was reset. ``Notices.show`` keeps each handle under its client; ``clear``
removes them all (``NotificationHandle.remove``); ``forget`` drops a client that went away.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any

import viser


class Notices:
    """The lasting notifications on show, by client id (any thread)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._shown: dict[int, list[Any]] = {}

    def show(self, client: viser.ClientHandle, title: str, body: str, **kw: Any) -> Any:
        """``client.add_notification(title, body, **kw)``, kept until ``clear``."""
        handle = client.add_notification(title, body, **kw)
        with self._lock:
            self._shown.setdefault(client.client_id, []).append(handle)
        return handle

    def count(self) -> int:
        with self._lock:
            return sum(len(h) for h in self._shown.values())

    def clear(self) -> int:
        """Take every kept notification down on its page; returns how many."""
        with self._lock:
            shown, self._shown = self._shown, {}
        n = 0
        for handles in shown.values():
            for h in handles:
                with contextlib.suppress(Exception):  # a page that is going away
                    h.remove()
                    n += 1
        return n

    def forget(self, client: viser.ClientHandle) -> None:
        """A client disconnected: its notifications went with its page."""
        with self._lock:
            self._shown.pop(client.client_id, None)
