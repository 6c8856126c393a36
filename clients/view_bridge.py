"""The stage view's fan-out: daemon messages -> JSON texts -> one bounded outbox per browser.

:class:`ViewBridge` turns each message of the daemon's results channel into the JSON object
of the WebSocket feed (``SPEC.md`` section 13: the msgpack map's fields, ``pos`` as nested
lists) once, and offers the text to every connected client's :class:`Outbox`. An outbox keeps
two kinds of message apart: *reliable* ones (``rank``, ``event``, ``status``, the view's own
``hello`` and ``library``) are queued in order and never dropped; *latest-only* ones
(``skeleton`` per stream, the view's ``link`` state) keep only the newest text per key, so
a browser that falls behind skips stale poses instead of drifting further back. A client
whose reliable queue passes ``max_pending`` is cut off (``Outbox.overflowed``; the server
closes it and the page reconnects to a fresh snapshot) rather than holding memory or anyone
else back: publishing costs the same whatever the slowest client does. A new client first
gets a snapshot (hello, last status, link, each stream's last rank and recent events).
Nothing here opens a socket or runs an event loop; ``view.py`` does both.
"""

from __future__ import annotations

import collections
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from motionwords.protocol import wire
from motionwords.protocol.messages import PROTOCOL_VERSION, Message

__all__ = ["FEED_VERSION", "LATEST_ONLY_TYPES", "STALE_STATUS_S", "feed_json", "dumps", "Outbox",
           "LinkState", "ViewBridge"]

#: Version of the view's own messages (``hello``, ``library``, ``link``): independent of the
#: wire protocol, whose messages pass through with their own ``v``.
FEED_VERSION = "1.0"
#: Message types of which a client only ever needs the newest (per stream).
LATEST_ONLY_TYPES = frozenset({"skeleton", "link"})
#: The daemon counts as unreachable once no status arrived for this long (it sends one a second).
STALE_STATUS_S = 3.0
#: Decimals kept of skeleton coordinates (body-size units: 1e-4 of a humerus is ~0.03 mm).
POS_DECIMALS = 4
#: Recent events per stream replayed to a client that connects.
N_EVENTS_KEPT = 50


def dumps(obj: dict[str, Any]) -> str:
    """Compact JSON text, refusing NaN (the feed is strict JSON)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


def feed_json(msg: Message) -> dict[str, Any]:
    """The WebSocket feed's JSON object of a daemon message: the msgpack map, ``pos`` as lists.

    >>> from motionwords.protocol.messages import Event
    >>> feed_json(Event("s1", "start", 3, 2, "walk_1", "walk", 0.75, 12.5))["kind"]
    'start'
    """
    out = {"v": PROTOCOL_VERSION, **wire.to_json(msg)}
    pos = out.get("pos")
    if isinstance(pos, list):
        out["pos"] = [[round(c, POS_DECIMALS) for c in row] for row in pos]
    return out


class Outbox:
    """What one client still has to receive: reliable texts in order, latest-only texts by key.

    Parameters
    ----------
    max_pending : int
        Reliable texts queued before the client counts as stalled (:attr:`overflowed`).
    notify : callable, optional
        Called (no arguments) whenever something is queued: the server's wake-up.
    """

    def __init__(self, max_pending: int = 5000, notify: Callable[[], None] | None = None) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.max_pending = max_pending
        self.notify = notify
        self._reliable: collections.deque[str] = collections.deque()
        self._latest: dict[tuple[str, str], str] = {}
        self.n_queued = 0
        self.n_replaced = 0
        self.overflowed = False

    def put(self, text: str) -> None:
        """Queue a reliable text (never dropped while the client keeps up)."""
        if self.overflowed:
            return
        if len(self._reliable) >= self.max_pending:
            self.overflowed = True
            self._reliable.clear()
            self._latest.clear()
        else:
            self._reliable.append(text)
            self.n_queued += 1
        if self.notify is not None:
            self.notify()

    def put_latest(self, key: tuple[str, str], text: str) -> None:
        """Queue a latest-only text: it replaces an unsent one of the same ``key``."""
        if self.overflowed:
            return
        if key in self._latest:
            self.n_replaced += 1
            del self._latest[key]  # re-inserted last: the map stays in arrival order
        self._latest[key] = text
        self.n_queued += 1
        if self.notify is not None:
            self.notify()

    def take(self, max_n: int = 256) -> list[str]:
        """Up to ``max_n`` texts to send now: reliable ones first, in order, then the latest ones."""
        out: list[str] = []
        while self._reliable and len(out) < max_n:
            out.append(self._reliable.popleft())
        while self._latest and len(out) < max_n:
            key = next(iter(self._latest))
            out.append(self._latest.pop(key))
        return out

    def __len__(self) -> int:
        return len(self._reliable) + len(self._latest)


@dataclass
class LinkState:
    """Whether the daemon is reachable, as the page's banner shows it.

    ``up`` is True while status messages keep arriving (one within :data:`STALE_STATUS_S`) and
    the last two control pings did not both fail; ``reason`` says in words why not.
    """

    up: bool
    reason: str
    status_age_s: float | None
    ping_ok: bool | None

    def to_json(self, results: str, control: str) -> dict[str, Any]:
        return {"v": FEED_VERSION, "type": "link", "daemon": "up" if self.up else "down", "reason": self.reason,
                "status_age_s": None if self.status_age_s is None else round(self.status_age_s, 2),
                "ping_ok": self.ping_ok, "results": results, "control": control}


class ViewBridge:
    """Fan-out of the daemon's results to the browsers, with a snapshot for newcomers.

    Parameters
    ----------
    results, control : str
        The daemon endpoints the view uses (shown on the page, in the banner).
    max_pending : int
        Per client, see :class:`Outbox`.
    clock : callable
        Seconds, monotonic (tests pass their own).
    stale_status_s : float
        The daemon counts as unreachable once no status arrived for this long.

    Attributes
    ----------
    counts : collections.Counter
        ``in`` (messages published), ``skeletons_replaced`` (stale poses skipped, all clients),
        ``overflowed`` (clients cut off), ``clients`` (connected since start).
    """

    def __init__(self, results: str = "", control: str = "", *, max_pending: int = 5000,
                 clock: Callable[[], float] = time.monotonic, stale_status_s: float = STALE_STATUS_S) -> None:
        self.results = results
        self.stale_status_s = stale_status_s
        self.control = control
        self.max_pending = max_pending
        self.clock = clock
        self.clients: list[Outbox] = []
        self.counts: collections.Counter[str] = collections.Counter()
        self.library: dict[str, Any] | None = None
        self._status_text: str | None = None
        self._status_at: float | None = None
        self._ranks: dict[str, str] = {}
        self._skeletons: dict[str, str] = {}
        self._events: dict[str, collections.deque[str]] = {}
        self._ping_failures = 0
        self._ping_ok: bool | None = None

    # -- clients --------------------------------------------------------------
    def add_client(self, notify: Callable[[], None] | None = None) -> Outbox:
        """A new client's outbox, holding the snapshot: hello, status, link, last ranks, events, poses."""
        box = Outbox(self.max_pending, notify)
        box.put(dumps(self.hello()))
        if self._status_text is not None:
            box.put(self._status_text)
        box.put_latest(("link", ""), dumps(self.link_json()))
        for stream, text in self._ranks.items():
            box.put(text)
            for event in self._events.get(stream, ()):
                box.put(event)
        for stream in self._events.keys() - self._ranks.keys():
            for event in self._events[stream]:
                box.put(event)
        for stream, text in self._skeletons.items():
            box.put_latest(("skeleton", stream), text)
        self.clients.append(box)
        self.counts["clients"] += 1
        return box

    def remove_client(self, box: Outbox) -> None:
        if box in self.clients:
            self.clients.remove(box)
            self.counts["skeletons_replaced"] += box.n_replaced

    def hello(self) -> dict[str, Any]:
        return {"v": FEED_VERSION, "type": "hello", "protocol": PROTOCOL_VERSION, "results": self.results,
                "control": self.control, "stale_status_s": self.stale_status_s, "library": self.library}

    # -- daemon messages --------------------------------------------------------
    def publish(self, msg: Message) -> None:
        """Convert one daemon message to JSON once and offer it to every client."""
        obj = feed_json(msg)
        kind = obj["type"]
        text = dumps(obj)
        self.counts["in"] += 1
        stream = obj.get("stream", "")
        if kind == "status":
            self._status_text, self._status_at = text, self.clock()
        elif kind == "rank":
            self._ranks[stream] = text
        elif kind == "event":
            self._events.setdefault(stream, collections.deque(maxlen=N_EVENTS_KEPT)).append(text)
        elif kind == "skeleton":
            self._skeletons[stream] = text
        if kind in LATEST_ONLY_TYPES:
            self._offer_latest((kind, stream), text)
        else:
            self._offer(text)

    def set_library(self, library: dict[str, Any] | None) -> None:
        """Describe the library the page draws (None: names and scores only) and tell every client."""
        self.library = library
        self._offer(dumps({"v": FEED_VERSION, "type": "library", "library": library}))

    def forget_stream(self, stream: str) -> None:
        """Drop a stream from the snapshot (it was evicted or reset)."""
        for table in (self._ranks, self._skeletons, self._events):
            table.pop(stream, None)

    def _offer(self, text: str) -> None:
        for box in self.clients:
            box.put(text)
        self._drop_overflowed()

    def _offer_latest(self, key: tuple[str, str], text: str) -> None:
        for box in self.clients:
            box.put_latest(key, text)

    def _drop_overflowed(self) -> None:
        stalled = [box for box in self.clients if box.overflowed]
        for box in stalled:
            self.remove_client(box)
            self.counts["overflowed"] += 1

    # -- reachability -------------------------------------------------------------
    def ping_result(self, ok: bool) -> None:
        """Record one control ping (the server pings about once a second)."""
        self._ping_ok = ok
        self._ping_failures = 0 if ok else self._ping_failures + 1

    def link(self) -> LinkState:
        now = self.clock()
        age = None if self._status_at is None else max(now - self._status_at, 0.0)
        fresh = age is not None and age <= self.stale_status_s
        ping_down = self._ping_failures >= 2
        if fresh and not ping_down:
            return LinkState(True, "", age, self._ping_ok)
        parts = []
        if age is None:
            parts.append(f"no status message has arrived from {self.results}")
        elif not fresh:
            parts.append(f"no status message from {self.results} for {_seconds(age)}")
        if self._ping_ok is False:
            parts.append(f"ping on {self.control} got no answer")
        return LinkState(False, "; ".join(parts), age, self._ping_ok)

    def link_json(self) -> dict[str, Any]:
        return self.link().to_json(self.results, self.control)

    def tick(self) -> LinkState:
        """Send every client the current link state (the server calls this twice a second)."""
        state = self.link()
        self._offer_latest(("link", ""), dumps(state.to_json(self.results, self.control)))
        return state


def _seconds(age_s: float) -> str:
    return f"{age_s:.0f} s" if math.isfinite(age_s) else "ever"
