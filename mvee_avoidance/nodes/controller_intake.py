"""
What controller_node does with each converted input.

hand it to the CommandSupervisor, or refuse it, and log each kind of problem once while it lasts (a
ProblemLog) and once when it clears.

ROS-free: the node converts the messages (ros/conversions.py) and passes in what came out (arrays,
ParsedObstacles, a conversion's ValueError text); the supervisor, the problem log, the logger,
the arm model (for the goal's reach) and the clock are given to the constructor.

- Joint states: (7,) positions, rad, and velocities, rad/s (None: from the last two states);
  an out-of-order stamp is ignored with one warning.
- Obstacles: in another frame than ``world_frame`` one warning, used as they are (no transform
  is applied); malformed primitives are dropped with one warning; an out-of-order stamp is
  ignored with one warning; without a stamp the arrival time stands in.
- Goal: (3,) m in ``world_frame`` (an empty frame id counts as it), within the arm's reach
  (``ArmModel.reach_margin`` >= 0); any other goal clears the current one and the arm holds
  ('no valid goal') until a valid one arrives.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from mvee_avoidance.core.control.supervisor import Accepted


def _shown(goal) -> list:
    return np.round(goal, 3).tolist()


class ControllerIntake:
    """
    The controller's inputs, checked and handed to ``supervisor``.

    Parameters
    ----------
    supervisor : CommandSupervisor
    problems : ProblemLog
        Logs each problem key once while it lasts.
    logger
        Has ``info(text)``: the accepted goals.
    model : ArmModel
        Its ``reach_margin(goal)`` (m, < 0 out of reach) judges goals.
    obstacle_topic : str
        The obstacle topic's name, for the log lines.
    clock : callable
        () -> now, seconds (the node's clock): the obstacles' arrival time.

    """

    def __init__(self, supervisor, problems, logger, model, obstacle_topic: str,
                 clock: Callable[[], float]):
        self.supervisor = supervisor
        self.problems = problems
        self._logger = logger
        self._model = model
        self.obstacle_topic = obstacle_topic
        self._clock = clock
        self.goal = None            # (3,) m, the goal in use, or None

    @property
    def shown_goal(self) -> list | None:
        """The goal in use rounded to the mm, as a list (log lines), or None."""
        return None if self.goal is None else _shown(self.goal)

    # ------------------------------------------------------------------ joint states
    def joint_state(self, stamp: float, q, qdot, now: float) -> Accepted:
        """Return a converted joint state: stamp s, q (7,) rad, qdot (7,) rad/s or None."""
        if self.supervisor.take_joint_state(stamp, q, qdot, now) is Accepted.OUT_OF_ORDER:
            self.problems.report('joint_states_order',
                                 f'joint_states out of order (stamp {stamp:.4f} s '
                                 'is older than the last one); ignored', warn=True)
            return Accepted.OUT_OF_ORDER
        self.problems.clear('joint_states', 'joint_states valid again')
        self.problems.clear('joint_states_order')
        return Accepted.TAKEN

    def joint_state_rejected(self, reason: str) -> None:
        """Return a joint state that could not be converted (``reason``: why)."""
        self.problems.report('joint_states', f'joint_states rejected: {reason}; holding position')

    # ------------------------------------------------------------------ obstacles
    def obstacle_frame(self, frame_id: str, world_frame: str) -> None:
        """Check the obstacles' frame: another than ``world_frame`` gets one warning."""
        self.problems.check_frame(
            'obstacle_frame', frame_id, world_frame,
            f"{self.obstacle_topic} in frame '{frame_id}', expected world_frame '{world_frame}'; "
            "used as if "
            f"in '{world_frame}' (no transform is applied): set world_frame:={frame_id} on both "
            "nodes or fix "
            f"the publisher", f"{self.obstacle_topic} in frame '{world_frame}' again")

    def cloud_rejected(self, reason: str) -> None:
        """Return an mvee/obstacle_primitives cloud that could not be read (``reason``: why)."""
        self.problems.report('obstacle_cloud', f'mvee/obstacle_primitives rejected: {reason}')

    def cloud(self, parsed) -> Accepted:
        """Return a readable mvee/obstacle_primitives cloud's ParsedObstacles."""
        self.problems.clear('obstacle_cloud', 'mvee/obstacle_primitives valid again')
        return self.obstacles(parsed)

    def obstacles(self, parsed) -> Accepted:
        """
        Parsedobstacles.

        (``primitives``, ``velocity`` (P, 3) m/s, ``stamp`` s or nan, ``errors``, optionally
        ``not_ready``) to the supervisor.
        """
        if parsed.errors:
            self.problems.report('obstacle_markers', f'obstacles: {len(parsed.errors)} malformed '
                                 f'primitive(s) ignored, first: {parsed.errors[0]}', warn=True)
        else:
            self.problems.clear('obstacle_markers', 'obstacles well-formed again')
        now = self._clock()
        stamp = parsed.stamp if math.isfinite(parsed.stamp) else now
        taken = self.supervisor.take_obstacles(stamp, parsed.primitives, parsed.velocity, now,
                                               getattr(parsed, 'not_ready', None))
        if taken is Accepted.OUT_OF_ORDER:
            self.problems.report('obstacles_order',
                                 f'{self.obstacle_topic} out of order (stamp {stamp:.4f} s '
                                 'is older than the last one); ignored', warn=True)
            return taken
        self.problems.clear('obstacles_order')
        return taken

    # ------------------------------------------------------------------ goal
    def goal_frame(self, frame_id: str, world_frame: str) -> bool:
        """Whether a goal_pose in ``frame_id`` can be used (else it is rejected here)."""
        if frame_id and frame_id != world_frame:
            self.reject_goal(f"goal_pose in frame '{frame_id}', expected '{world_frame}'")
            return False
        return True

    def set_goal(self, goal, source: str) -> bool:
        """Take a goal (3,) m in world_frame from ``source`` (for the log): used if in reach."""
        margin = self._model.reach_margin(goal)
        if margin < 0:
            self.reject_goal(f'{source} {_shown(goal)} is out of reach by {-margin:.3f} m')
            return False
        self.goal = np.array(goal, dtype=np.float64)
        self.supervisor.set_goal(self.goal)
        self.problems.clear('goal', f'new goal {_shown(self.goal)} accepted')
        self._logger.info(f'goal {_shown(self.goal)} from {source}')
        return True

    def reject_goal(self, message: str) -> None:
        """No valid goal (``message``: why): the arm holds until one arrives."""
        self.goal = None
        self.supervisor.set_goal(None)
        self.problems.report('goal', f'{message}; holding position until a valid goal arrives')
