"""
Counting what became of every frame of a sensor stream.

processed, superseded by a newer one, lost on the way (gaps in the stamps) or dropped for a reason.
"""
from __future__ import annotations

from collections import Counter, deque


class FrameStats:
    """
    What became of every frame of a sensor stream, for a statistics line and diagnostics.

    Every frame the node takes from the middleware is ``received`` (its stamp), and then
    exactly one of: ``processed``, ``superseded`` (a newer frame was taken before it could be
    worked on: the node always works on the newest), ``dropped`` for a reason, or it is still
    ``pending`` (waiting, e.g. for its joint state). Frames that never reached the node (lost
    in the middleware, overwritten in a full queue) are counted from gaps in the stamps:
    per run of stamps, ``round(span / period) + 1`` frames were sent and the distinct stamps
    received are subtracted. ``period`` is the camera's (1 / rate) when known, else the median
    of the recent one-frame steps (steps shorter than 1.5x the shortest of the last 64), so
    losses do not inflate it. A stamp more than ``pause`` seconds after the last, or going back
    by more than that, starts a new run (a paused camera, a replayed bag starting again).

    Parameters
    ----------
    period : float, optional
        Camera frame period, seconds (None or 0: estimate from the stamps).
    pause : float
        Seconds of silence in the stamps that count as a pause, not as lost frames.

    """

    def __init__(self, period: float | None = None, pause: float = 5.0):
        self.period = float(period) if period else None
        self.pause = float(pause)
        self.received = 0
        self.processed = 0
        self.superseded = 0
        self.dropped = Counter()
        self.pending = 0
        self._steps = deque(maxlen=64)
        self._runs = []               # (first, last, distinct) of finished runs
        self._run = None              # [first, last, distinct] of the current run
        self.last_stamp = None

    # ------------------------------------------------------------------ events
    def receive(self, stamp: float) -> None:
        """Return a frame with this stamp (seconds) was taken from the middleware."""
        stamp = float(stamp)
        self.received += 1
        self.last_stamp = stamp
        run = self._run
        if run is None or stamp - run[1] > self.pause or run[1] - stamp > self.pause:
            if run is not None:
                self._runs.append(tuple(run))
            self._run = [stamp, stamp, 1]
            return
        if stamp > run[1]:
            self._steps.append(stamp - run[1])
            run[1] = stamp
            run[2] += 1
        elif run[0] <= stamp < run[1]:
            run[2] += 1               # late (out of order): it fills a gap
        elif stamp < run[0]:
            run[0] = stamp
            run[2] += 1

    def process(self) -> None:
        self.processed += 1

    def supersede(self, count: int = 1) -> None:
        self.superseded += int(count)

    def drop(self, reason: str) -> None:
        self.dropped[reason] += 1

    # ------------------------------------------------------------------ results
    def camera_period(self) -> float | None:
        """Period for counting lost frames (given, or estimated; None: not yet known)."""
        if self.period:
            return self.period
        if not self._steps:
            return None
        steps = sorted(self._steps)
        single = [s for s in steps if s < 1.5 * steps[0]]
        return single[len(single) // 2]

    @property
    def lost(self) -> int:
        """Frames missing from the stamps received (never reached the node)."""
        period = self.camera_period()
        if not period:
            return 0
        runs = self._runs + ([tuple(self._run)] if self._run is not None else [])
        return sum(max(0, int(round((last - first) / period)) + 1 - distinct)
                   for first, last, distinct in runs)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    @property
    def sent(self) -> int:
        """Frames the camera sent, as far as the stamps tell: received + lost."""
        return self.received + self.lost

    @property
    def not_processed(self) -> int:
        """Frames not processed (lost + superseded + dropped + pending)."""
        return self.lost + self.superseded + self.dropped_total + self.pending

    def summary(self) -> str:
        """One line: 'P of S frames processed; L lost (...), U superseded, D dropped (...)'."""
        period = self.camera_period()
        reasons = ', '.join(f'{k} {v}' for k, v in sorted(self.dropped.items()))
        text = (f'{self.processed} of {self.sent} frames processed; {self.lost} lost (gaps in the '
                'stamps'
                + (f' at a {period * 1e3:.1f} ms camera period)' if period
                   else ', camera period not known yet)')
                + f', {self.superseded} superseded by a newer frame, {self.dropped_total} dropped'
                + (f' ({reasons})' if reasons else ''))
        if self.pending:
            text += f', {self.pending} waiting'
        return text

    def values(self) -> dict:
        """Return the counters by name (diagnostics key-values)."""
        period = self.camera_period()
        out = {'frames sent (received + lost)': self.sent, 'frames received': self.received,
               'frames processed': self.processed, 'frames lost': self.lost,
               'frames superseded': self.superseded, 'frames dropped': self.dropped_total,
               'frames waiting': self.pending,
               'camera period (ms)': f'{period * 1e3:.2f}' if period else 'unknown'}
        for reason, count in sorted(self.dropped.items()):
            out[f'dropped: {reason}'] = count
        return out
