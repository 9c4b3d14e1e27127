"""
What perception_node tells about its frames: the statistics line and the /diagnostics values.

No ROS here (the node builds the DiagnosticStatus from :class:`FrameStatus` with
``conversions.diagnostic_status``); times are seconds of a steady clock, passed in as ``now``.

The counts (``nodes.frame_stats.FrameStats``: processed, superseded, dropped by reason, lost,
waiting) go into a statistics line, at most every :data:`REPORT_PERIOD` while frames come,
:data:`QUIET_PERIOD` after the last frame (so a short bag or a stopped camera gets one) and at
shutdown, each with the processing times since the line before; and into ``/diagnostics``
(diagnostic_msgs/DiagnosticArray, once a second and at shutdown; one status named ``<node
name>: depth frames``): OK when every frame since the last status was processed, WARN when some
were not or none came for :data:`NO_FRAMES_WARNING`, ERROR when frames came and none was
processed.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ['FrameReport', 'FrameStatus', 'NO_FRAMES_WARNING', 'QUIET_PERIOD', 'REPORT_PERIOD']

#: Statistics line: at most this often while frames come (s, steady clock) ...
REPORT_PERIOD = 10.0
#: ... and once this long after the last frame (s), so a short bag or a stopped camera gets one.
QUIET_PERIOD = 2.0
#: No frame for this long (s) after frames came: the diagnostics status turns WARN.
NO_FRAMES_WARNING = 5.0


class FrameStatus(NamedTuple):
    """
    One diagnostics status of the frame stream, as plain data.

    ``level`` is a diagnostic_msgs/DiagnosticStatus level name ('OK', 'WARN', 'ERROR');
    ``values`` the key-values in order (str keys, values shown with ``str``).
    """

    level: str
    message: str
    hardware_id: str
    values: dict


class FrameReport:
    """
    The bookkeeping behind the statistics line and the diagnostics status.

    Parameters
    ----------
    stats : FrameStats
        The frame counts (``summary()``, ``values()``, ``received``, ``processed``,
        ``not_processed``, ``last_stamp``).
    now : float
        Steady seconds at the start (the first line's interval starts here).

    """

    def __init__(self, stats, now: float):
        self.stats = stats
        self.first_frame: float | None = None   # steady s of the first depth image
        self.last_frame: float | None = None    # steady s of the last frame taken
        self.last_line = float(now)             # steady s of the last statistics line
        self.hardware_id = ''                   # frame_id of the last frame taken
        self.processing_times: list[float] = []   # s per frame processed since the last line
        self._line_mark = (0, 0)                # (received, processed) at the last line
        self._status_mark: tuple[int, int, int] | None = None   # counts at the last status

    def frame_taken(self, now: float, frame_id: str) -> None:
        """Return a depth image taken at steady ``now`` s, in ``frame_id``."""
        self.last_frame = now
        if self.first_frame is None:
            self.first_frame = now
        self.hardware_id = frame_id

    def frame_processed(self, seconds: float) -> None:
        """Return a frame went through, ``seconds`` after its callback started."""
        self.processing_times.append(seconds)

    def since_first_frame(self, now: float) -> float | None:
        """Seconds since the first depth image (None: none yet)."""
        return None if self.first_frame is None else now - self.first_frame

    def statistics_line(self, now: float) -> str:
        """Return the counts since the start and the processing times since the last line."""
        line = self.stats.summary()
        if self.processing_times:
            ms = np.asarray(self.processing_times) * 1e3
            line += (f'; last {now - self.last_line:.1f} s: {ms.size} frames processed, '
                     f'median {np.median(ms):.1f} ms, max {ms.max():.1f} ms per frame')
        return line

    def due_line(self, now: float, final: bool = False) -> str | None:
        """
        Return the statistics line when one is due (``final``: at shutdown, always), else None.

        One is due when frames came since the last and they stopped :data:`QUIET_PERIOD` ago or
        the last line is :data:`REPORT_PERIOD` old; it starts a new interval of processing times.
        """
        mark = (self.stats.received, self.stats.processed)
        news = mark != self._line_mark
        quiet = self.last_frame is None or now - self.last_frame >= QUIET_PERIOD
        if not (final or (news and (quiet or now - self.last_line >= REPORT_PERIOD))):
            return None
        line = ('at shutdown: ' if final else '') + self.statistics_line(now)
        self.processing_times = []
        self.last_line = now
        self._line_mark = mark
        return line

    def status(self, now: float) -> FrameStatus:
        """
        Return the diagnostics status.

        level and message from the frames since the last status, the key-values (counts since the
        start) from the stats.
        """
        stats = self.stats
        counters = (stats.received, stats.processed, stats.not_processed)
        before = self._status_mark or (0, 0, 0)
        received, processed, missed = (a - b for a, b in zip(counters, before))
        self._status_mark = counters
        if received and not processed:
            level = 'ERROR'
            message = f'{received} frames received since the last status, none processed'
        elif self.last_frame is None:
            level, message = 'WARN', 'no depth frame received yet'
        elif now - self.last_frame >= NO_FRAMES_WARNING:
            level, message = 'WARN', f'no depth frame for {now - self.last_frame:.0f} s'
        elif missed:
            level, message = 'WARN', f'{missed} frames not processed since the last status'
        else:
            level, message = 'OK', 'every frame processed'
        values = stats.values()
        values['last frame stamp (s)'] = '' if stats.last_stamp is None \
            else f'{stats.last_stamp:.6f}'
        if self.processing_times:
            values['processing median (ms)'] = f'{np.median(self.processing_times) * 1e3:.1f}'
        return FrameStatus(level, message, self.hardware_id, values)
