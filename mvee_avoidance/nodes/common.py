"""What every node shares: the Fast DDS profile, QoS profiles by kind of data, logging a
problem once, and counting what became of every frame of a sensor stream.

QoS (DESIGN.md conventions): images use the sensor-data profile (best effort, keep last 5);
commands and state are reliable with a short queue; latched data (the goal, camera info) is
TRANSIENT_LOCAL depth 1 so a late subscriber still gets the last one.

Importing this module points Fast DDS at the package's profile (config/fastdds.xml: a
shared-memory segment large enough for depth images; see the file for the measurements) unless
FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE is set already. Every node and
tool imports it before creating a participant, and processes they start inherit the setting.
"""
from __future__ import annotations

import os
from collections import Counter, deque

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

#: The environment variables Fast DDS reads its default XML profile from (2.x, 3.x).
DDS_PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def package_dds_profile():
    """Path of config/fastdds.xml (source tree or colcon install), or None when not found."""
    from mvee_avoidance import package_file
    try:
        return package_file('config', 'fastdds.xml')
    except FileNotFoundError:
        return None


def use_package_dds_profile(environ=None):
    """Point Fast DDS at config/fastdds.xml unless the user chose a profile (or none).

    Sets both :data:`DDS_PROFILE_VARIABLES` in ``environ`` (default ``os.environ``) when
    neither is set; has to happen before the process creates its first DDS participant
    (``rclpy.init``). Returns the profile in effect (the user's, the package's, or None).
    """
    environ = os.environ if environ is None else environ
    for name in DDS_PROFILE_VARIABLES:
        if name in environ:
            return environ[name] or None
    profile = package_dds_profile()
    if profile is None:
        return None
    for name in DDS_PROFILE_VARIABLES:
        environ[name] = str(profile)
    return str(profile)


use_package_dds_profile()

SENSOR_QOS = qos_profile_sensor_data
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE)
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                         reliability=ReliabilityPolicy.RELIABLE)
#: What the simulator publishes images with: reliable, so that a reliable subscriber loses none
#: (measured here: best-effort 640x480 depth over Fast DDS on one machine lost ~30% of the frames);
#: best-effort subscribers (the sensor-data profile, as for a real camera) still match it.
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: A state subscription that must not lose messages while its node is busy with a frame:
#: joint states at up to 1 kHz over a 100 ms frame (STATE_QOS's 10 overwrote all but the
#: newest 10, and the self-filter then lacked the joint state at the image time).
STATE_INTAKE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                              reliability=ReliabilityPolicy.RELIABLE)
#: Queue of an image subscription that takes every waiting frame and keeps the newest: deep
#: enough that frames arriving during a slow frame are counted (superseded) rather than
#: overwritten unseen in the middleware.
IMAGE_INTAKE_DEPTH = 10


def image_intake_qos(reliable: bool) -> QoSProfile:
    """Image subscription QoS: keep last :data:`IMAGE_INTAKE_DEPTH`, best effort or reliable."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=IMAGE_INTAKE_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT)


def take_waiting(subscription, limit: int = 1000) -> list:
    """The messages already waiting in ``subscription``'s queue, taken now, oldest first.

    A callback uses it to see everything that arrived while its node was busy (rclpy's
    executor hands over one message per subscription per wait): the newest frame, or every
    joint state. At most ``limit`` messages.
    """
    taken = []
    while len(taken) < limit:
        with subscription.handle:
            message_info = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        if message_info is None:
            break
        taken.append(message_info[0])
    return taken


class ProblemLog:
    """Logs each kind of problem once while it lasts, and once more when it clears.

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

    def check_frame(self, key: str, frame_id: str, expected: str, mismatch: str, again: str) -> None:
        """Warn once (``mismatch``) while messages come in ``frame_id`` != ``expected`` (an empty
        frame id counts as right); say ``again`` when they are right once more."""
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


class FrameStats:
    """What became of every frame of a sensor stream, for a statistics line and diagnostics.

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
        """A frame with this stamp (seconds) was taken from the middleware."""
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
        """The period used to count lost frames (given, or estimated; None: not known yet)."""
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
        return sum(max(0, int(round((last - first) / period)) + 1 - distinct) for first, last, distinct in runs)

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
        text = (f'{self.processed} of {self.sent} frames processed; {self.lost} lost (gaps in the stamps'
                + (f' at a {period * 1e3:.1f} ms camera period)' if period else ', camera period not known yet)')
                + f', {self.superseded} superseded by a newer frame, {self.dropped_total} dropped'
                + (f' ({reasons})' if reasons else ''))
        if self.pending:
            text += f', {self.pending} waiting'
        return text

    def values(self) -> dict:
        """The counters by name (diagnostics key-values)."""
        period = self.camera_period()
        out = {'frames sent (received + lost)': self.sent, 'frames received': self.received,
               'frames processed': self.processed, 'frames lost': self.lost,
               'frames superseded': self.superseded, 'frames dropped': self.dropped_total,
               'frames waiting': self.pending,
               'camera period (ms)': f'{period * 1e3:.2f}' if period else 'unknown'}
        for reason, count in sorted(self.dropped.items()):
            out[f'dropped: {reason}'] = count
        return out


#: Seconds a node's clean-up after spinning may take before it is reported and cut short.
SHUTDOWN_GRACE_S = 8.0
#: Longest wait of the spin loop (s): how soon a stop request (SIGINT, SIGTERM) is seen.
SPIN_STEP_S = 0.1


class _StopRequest:
    """SIGINT and SIGTERM handlers: a stop while the node starts interrupts its construction
    (KeyboardInterrupt), a stop while it spins ends the spin loop at its next step; any
    further request is ignored (see :meth:`restore`).

    rclpy's own handlers shut the ROS context down inside the signal, so everything a node
    does afterwards (its last statistics line, a timer callback still running) fails on an
    invalid context (``RCLError: Failed to publish``); with these the context stays valid until
    the node is destroyed.
    """

    def __init__(self):
        import signal
        self.requested = False
        self.spinning = False
        self._previous = {sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum, frame):
        if self.requested:
            # already stopping: a supervisor's escalation must not cut the clean-up short or
            # raise where nothing catches it (SHUTDOWN_GRACE_S still bounds a clean-up that hangs)
            return
        self.requested = True
        if not self.spinning:
            raise KeyboardInterrupt

    def restore(self):
        """The handlers from before; after a stop request SIGINT and SIGTERM are ignored instead.

        The process is then on its way out: a supervisor that escalates (mvee_bringup sends
        SIGTERM when a node is still alive 10 s after SIGINT, e.g. on a loaded machine) must not
        turn a clean stop into death by the default SIGTERM action while the interpreter exits.
        """
        import signal
        for sig, handler in self._previous.items():
            signal.signal(sig, signal.SIG_IGN if self.requested else handler)


def run_node(node_class, args=None) -> int:
    """A node's ``main``: init, build ``node_class()``, spin until SIGINT, SIGTERM or shutdown, clean up.

    ``--help`` (before any ``--ros-args``) prints ``node_class.INTERFACE``'s help and returns 0
    without starting ROS. Invalid start-up parameters print one line (``<node>: parameter
    'name' = value violates rule``) to stderr and return 2. A stop by SIGINT or SIGTERM
    destroys the node while its context is still valid and returns 0.
    """
    import faulthandler
    import signal
    import sys

    from mvee_avoidance.nodes.interface import help_text, wants_help
    from mvee_avoidance.nodes.parameters import EXIT_INVALID_PARAMETERS, InvalidParameters
    interface = getattr(node_class, 'INTERFACE', None)
    if interface is not None and wants_help(args):
        try:
            print(help_text(interface), flush=True)
        except BrokenPipeError:          # `--help | head`: the reader has all it wanted
            sys.stdout = None
        return 0

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    # SIGUSR1 prints every thread's stack (bringup sends it before SIGKILL); a shutdown that
    # has not finished after SHUTDOWN_GRACE_S prints them and exits instead of hanging
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    stop = _StopRequest()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    code = 0
    try:
        node = node_class()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        stop.spinning = True
        while not stop.requested and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_STEP_S)
    except InvalidParameters as error:
        name = interface.name if interface is not None else node_class.__name__
        print(f'{name}: {error}', file=sys.stderr, flush=True)
        code = EXIT_INVALID_PARAMETERS
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stop.spinning = False
        faulthandler.dump_traceback_later(SHUTDOWN_GRACE_S, exit=True)
        try:
            if executor is not None:
                executor.shutdown()
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
        except KeyboardInterrupt:     # the first stop request came during the clean-up (after an error)
            pass
        faulthandler.cancel_dump_traceback_later()
        stop.restore()
    return code
