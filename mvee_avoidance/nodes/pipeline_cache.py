"""
perception_node's PerceptionPipeline.

built when first needed for the camera and parameters in effect, built again after any of them
changed (which learns the background again).

No ROS here. The camera pose is the parameters' (``settings.extrinsics``) or, with the pose
from tf, the latest one found there (:meth:`PipelineCache.use_tf_pose`).
"""
from __future__ import annotations

import numpy as np

from mvee_avoidance.core.geometry.camera import CameraExtrinsics, CameraIntrinsics
from mvee_avoidance.core.perception import PerceptionParameters, PerceptionPipeline
from mvee_avoidance.core.perception.segmentation import BackgroundModel

__all__ = ['PipelineCache', 'warm_up']


class PipelineCache:
    """
    The pipeline for the current camera and settings.

    Parameters
    ----------
    arm : ArmModel
        The arm, for its fixed parts and keep-out zone (used with the self-filter only).
    problems : ProblemLog-like
        ``report(key, message)``: a ``background_file`` that cannot be loaded is reported as
        ``background`` (a background is learned instead).

    """

    def __init__(self, arm, problems):
        self.arm = arm
        self.problems = problems
        self.tf_extrinsics: CameraExtrinsics | None = None   # the camera pose from tf, if any
        self._pipeline: PerceptionPipeline | None = None

    def invalidate(self) -> None:
        """Build the pipeline again on the next frame (new intrinsics or parameters)."""
        self._pipeline = None

    def get(self, intrinsics: CameraIntrinsics, settings, use_tf: bool) -> PerceptionPipeline:
        """
        Return the pipeline for ``intrinsics`` and the node's settings, built now if needed.

        The pipeline (built now if needed) for ``intrinsics`` and the node's ``settings``
        (``perception``, ``extrinsics``, ``background_file``, ``self_filter``); ``use_tf``: the
        camera pose is :attr:`tf_extrinsics` instead of ``settings.extrinsics``.
        """
        if self._pipeline is None:
            background = None
            if settings.background_file:
                try:
                    background = BackgroundModel.load(settings.background_file)
                except (OSError, ValueError) as error:
                    self.problems.report('background', 'background_file '
                                                       f'{settings.background_file!r} not usable '
                                         f'({error}); learning one instead')
            # the arm's fixed parts and its keep-out zone come with the self-filter (an arm in
            # view)
            extrinsics = self.tf_extrinsics if use_tf else settings.extrinsics
            self._pipeline = PerceptionPipeline(intrinsics, extrinsics, settings.perception,
                                                background,
                                                arm=self.arm if settings.self_filter else None)
        return self._pipeline

    def use_tf_pose(self, position, quaternion) -> bool:
        """
        Return the camera pose found on tf: position (3,) m, quaternion (x, y, z, w).

        True when it differs from the one in use (within 1 um, 1e-9 in the rotation matrix): the
        pipeline is then built again with it.
        """
        extrinsics = CameraExtrinsics.from_pose(position, quaternion)
        old = self.tf_extrinsics
        if old is not None and (np.allclose(old.translation, extrinsics.translation, atol=1e-6,
                                            rtol=0)
                                and np.allclose(old.rotation, extrinsics.rotation, atol=1e-9,
                                                rtol=0)):
            return False
        self.tf_extrinsics = extrinsics
        self._pipeline = None
        return True

    def relearn_background(self) -> None:
        """Learn the background again from the next frames (keep the scene empty meanwhile)."""
        if self._pipeline is not None:
            self._pipeline.relearn_background()


def warm_up(parameters: PerceptionParameters) -> None:
    """
    Compile (or load from numba's cache) the pipeline's kernels before the first frame.

    one 80x60 frame with one object through a pipeline of ``parameters`` (no background).
    """
    intrinsics = CameraIntrinsics(60.0, 60.0, 40.0, 30.0, 80, 60)
    params = parameters.replace(background_frames=0, min_component_area=10)
    pipeline = PerceptionPipeline(intrinsics, CameraExtrinsics.identity(), params)
    depth = np.full((60, 80), np.nan, dtype=np.float32)
    depth[10:50, 30:45] = 2.0
    pipeline.process(depth, 0.0, None)
