"""STATUSTEXT rate limiting: repeats of one kind of fault at most once per interval, the ones
held back counted and said with the next."""

from __future__ import annotations

import re


class StatusTexts:
    """STATUSTEXT with repeats of one kind of fault limited to one per ``min_interval_s``; the
    ones held back are counted and said with the next ("+N more")."""

    def __init__(self, min_interval_s: float = 1.0):
        self.min_interval_s = min_interval_s
        self._last: dict = {}  # key -> monotonic time of the last one sent
        self._held: dict = {}  # key -> (severity, text, count)
        self.sent = 0
        self.suppressed = 0

    @staticmethod
    def key_of(text: str) -> str:
        return re.sub(r"[-+0-9.]+", "#", text)

    def add(self, severity: int, text: str, now: float, limit: bool = True) -> list:
        if not limit:
            self.sent += 1
            return [(severity, text)]
        key = self.key_of(text)
        last = self._last.get(key)
        if last is not None and now - last < self.min_interval_s:
            _, _, n = self._held.get(key, (severity, text, 0))
            self._held[key] = (severity, text, n + 1)
            self.suppressed += 1
            return []
        self._last[key] = now
        self.sent += 1
        return [(severity, text)]

    def flush(self, now: float) -> list:
        out = []
        for key, (sev, text, n) in list(self._held.items()):
            if now - self._last.get(key, 0.0) >= self.min_interval_s:
                del self._held[key]
                self._last[key] = now
                self.sent += 1
                out.append((sev, f"{text} (+{n - 1} more)" if n > 1 else text))
        return out
