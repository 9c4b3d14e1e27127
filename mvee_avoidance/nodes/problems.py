"""Logging a problem once: the first time with its message, then only counted."""
from __future__ import annotations


class ProblemLog:
    """
    Logs each kind of problem once while it lasts, and once more when it clears.

    A node calls ``report(key, message)`` on every bad input; only the first report of a key is
    logged (as an error, with how to fix it in the message), later ones are counted. ``clear``
    logs that the problem is gone (with the count) so the log tells the whole story in two lines.
    """

    def __init__(self, logger):
        self._logger = logger
        self._active: dict[str, int] = {}
        self.total = 0

    def report(self, key: str, message: str, warn: bool = False) -> None:
        self.total += 1
        if key in self._active:
            self._active[key] += 1
            return
        self._active[key] = 1
        (self._logger.warning if warn else self._logger.error)(message)

    def check_frame(self, key: str, frame_id: str, expected: str, mismatch: str,
                    again: str) -> None:
        """
        Warn once while messages come in the wrong frame; say when they are right again.

        Warn once (``mismatch``) while messages come in ``frame_id`` != ``expected`` (an empty
        frame id counts as right); say ``again`` when they are right once more.
        """
        if frame_id and frame_id != expected:
            self.report(key, mismatch, warn=True)
        else:
            self.clear(key, again)

    def clear(self, key: str, message: str | None = None) -> None:
        count = self._active.pop(key, 0)
        if count:
            text = message or f'{key}: resolved'
            self._logger.info(f'{text} (after {count} occurrence{"s" if count != 1 else ""})')

    def active(self, key: str) -> bool:
        return key in self._active

    def count(self, key: str) -> int:
        return self._active.get(key, 0)
