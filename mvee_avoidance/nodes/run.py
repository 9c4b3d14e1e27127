"""Running a node: start-up, spinning, SIGINT/SIGTERM and a bounded clean-up."""
from __future__ import annotations

from mvee_avoidance.ros.qos import use_package_dds_profile


#: Seconds a node's clean-up after spinning may take before it is reported and cut short.
SHUTDOWN_GRACE_S = 8.0
#: Longest wait of the spin loop (s): how soon a stop request (SIGINT, SIGTERM) is seen.
SPIN_STEP_S = 0.1


class _StopRequest:
    """
    SIGINT and SIGTERM handlers.

    a stop while the node starts interrupts its construction (KeyboardInterrupt), a stop while it
    spins ends the spin loop at its next step; any further request is ignored (see
    :meth:`restore`).

    rclpy's own handlers shut the ROS context down inside the signal, so everything a node
    does afterwards (its last statistics line, a timer callback still running) fails on an
    invalid context (``RCLError: Failed to publish``); with these the context stays valid until
    the node is destroyed.
    """

    def __init__(self):
        import signal
        self.requested = False
        self.spinning = False
        self._previous = {
            sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)}

    def _handle(self, signum, frame):
        if self.requested:
            # already stopping: a supervisor's escalation must not cut the clean-up short or
            # raise where nothing catches it (SHUTDOWN_GRACE_S still bounds a clean-up that hangs)
            return
        self.requested = True
        if not self.spinning:
            raise KeyboardInterrupt

    def restore(self):
        """
        Return the handlers from before.

        after a stop request SIGINT and SIGTERM are ignored instead.

        The process is then on its way out: a supervisor that escalates (mvee_bringup sends
        SIGTERM when a node is still alive 10 s after SIGINT, e.g. on a loaded machine) must not
        turn a clean stop into death by the default SIGTERM action while the interpreter exits.
        """
        import signal
        for sig, handler in self._previous.items():
            signal.signal(sig, signal.SIG_IGN if self.requested else handler)


def run_node(node_class, args=None) -> int:
    """
    Return a node's ``main``.

    init, build ``node_class()``, spin until SIGINT, SIGTERM or shutdown, clean up.

    ``--help`` (before any ``--ros-args``) prints ``node_class.INTERFACE``'s help and returns 0
    without starting ROS. Invalid start-up parameters print one line (``<node>: parameter
    'name' = value violates rule``) to stderr and return 2. A stop by SIGINT or SIGTERM
    destroys the node while its context is still valid and returns 0.
    """
    use_package_dds_profile()   # before any participant exists (idempotent)
    import faulthandler
    import signal
    import sys

    from mvee_avoidance.nodes.interface import help_text, wants_help
    from mvee_avoidance.ros.parameters import EXIT_INVALID_PARAMETERS, InvalidParameters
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
        # the first stop request came during the clean-up (after an error)
        except KeyboardInterrupt:
            pass
        faulthandler.cancel_dump_traceback_later()
        stop.restore()
    return code
