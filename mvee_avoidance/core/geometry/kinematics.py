"""
Kinematics of a 7-DOF serial arm loaded from a URDF: forward kinematics, skeleton, Jacobians.

Collision meshes are read (trimesh) only to size the capsules of links that have no sphere or
cylinder collision elements (core/geometry/capsule_fit.py); visual geometry is never read.

The world frame is the base link's frame; lengths in metres, angles in radians.

Link index convention: index ``k`` in 0..7 is the chain link moved by joints 1..k (0 = the base,
7 = the last link). Links attached by fixed joints share the index of the link they hang from, so
a tool flange such as ``tool0`` has index 7. Every method taking a ``link`` accepts such a name or
an index.

Hot path (500 Hz control loop): :meth:`ArmModel.forward` is one batched Rodrigues formula and a
7-step product of precomputed 4x4 transforms; :meth:`ArmModel.point_jacobians` evaluates all
control-point Jacobians in one vectorised expression from a :class:`ForwardKinematics` result.
"""
from __future__ import annotations

import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mvee_avoidance.core.geometry.capsule_fit import fit_capsule, segment_radius
from mvee_avoidance.core.validation import finite_array

N_JOINTS = 7
_MOVABLE_TYPES = ('revolute', 'continuous')
# Joint origins closer than this are one skeleton point (metres).
_COINCIDENT_TOL = 1e-9
# Collision radii of one link that differ by more than this are inconsistent (metres).
_RADIUS_TOL = 1e-9

__all__ = ['ArmModel', 'ForwardKinematics', 'JointLimits', 'RobotSkeleton', 'N_JOINTS',
           'with_segment_radii']


def _readonly(array):
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class JointLimits:
    """
    Joint limits of the 7 chain joints, in chain order.

    Attributes
    ----------
    lower, upper : ndarray, shape (7,)
        Position limits, radians (-inf / +inf for continuous joints).
    velocity : ndarray, shape (7,)
        Speed limits, rad/s (inf where the URDF gives none).
    effort : ndarray, shape (7,)
        Torque limits, N m (inf where the URDF gives none).

    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True)
class ForwardKinematics:
    """
    Forward kinematics of one configuration, computed once by :meth:`ArmModel.forward`.

    All arrays are read-only, world (= base link) frame, metres.

    Attributes
    ----------
    q : ndarray, shape (7,)
        The joint positions, radians.
    link_transforms : ndarray, shape (8, 4, 4)
        Pose of the link frame of index 0..7 (index 0 is the base: identity).
    joint_positions : ndarray, shape (7,3)
        Origin of joint k+1 (row k); equal to the origin of link k+1.
    joint_axes : ndarray, shape (7,3)
        Unit rotation axis of joint k+1 (row k).
    tool_transform : ndarray, shape (4,4)
        Tip link pose moved by the tool offset (orientation of the tip link).
    tool_point : ndarray, shape (3,)
        The tool point, origin of ``tool_transform``.

    """

    q: np.ndarray
    link_transforms: np.ndarray
    joint_positions: np.ndarray
    joint_axes: np.ndarray
    tool_transform: np.ndarray
    tool_point: np.ndarray


@dataclass(frozen=True)
class RobotSkeleton:
    """
    The arm as S capsules: segments between distinct joint origins, the last one to the tool.

    Attributes
    ----------
    points : ndarray, shape (S+1, 3)
        Distinct joint origins in chain order (coincident consecutive ones merged), then the tool
        point, metres. The last segment has zero length when the tool point coincides with the
        last joint origin (then that capsule is a sphere).
    start, end : ndarray, shape (S, 3)
        Segment endpoints, ``points[:-1]`` and ``points[1:]``.
    radius : ndarray, shape (S,)
        Capsule radius of each segment, metres.
    link_index : ndarray of int, shape (S,)
        Index of the link each segment is rigid in.

    """

    points: np.ndarray
    start: np.ndarray
    end: np.ndarray
    radius: np.ndarray
    link_index: np.ndarray


def _skew(v):
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _translation(xyz):
    transform = np.eye(4)
    transform[:3, 3] = xyz
    return transform


def _as_transform(origin):
    return np.eye(4) if origin is None else np.array(origin, dtype=np.float64).reshape(4, 4)


class BaseCapsules(NamedTuple):
    """Capsules (B) bounding the collision shapes of the fixed links, base frame, metres."""

    start: np.ndarray       # (B, 3)
    end: np.ndarray         # (B, 3)
    radius: np.ndarray      # (B,)
    skipped: tuple          # names of fixed links whose collision meshes are not bounded


def _fixed_capsules(spec, rigid, meshes) -> BaseCapsules:
    """
    Return a capsule around every sphere, cylinder, box and mesh of the links rigid in link 0.

    A cylinder (radius r, length L) is bounded by the capsule on its axis of length L and
    radius r; a box by the capsule along its longest edge with the half-diagonal of the other
    two as radius; a sphere is a capsule of zero length; a mesh by the capsule
    :func:`~mvee_avoidance.core.geometry.capsule_fit.fit_capsule` fits to its vertices. A mesh that
    is
    not read (``meshes`` is None, or its file is missing) lists its link in ``skipped``.
    """
    start, end, radius, skipped = [], [], [], []
    for name, (index, offset) in rigid.items():
        if index != 0:
            continue
        for collision in spec.links_by_name[name].collisions or ():
            frame = offset @ (np.eye(4) if collision.origin is None
                              else np.asarray(collision.origin, float))
            geometry = collision.geometry
            if geometry.mesh is not None:
                vertices = None if meshes is None else meshes.vertices(geometry.mesh)
                if vertices is None:
                    skipped.append(name)
                    continue
                a, b, r = fit_capsule(vertices @ frame[:3, :3].T + frame[:3, 3])
                start.append(a)
                end.append(b)
                radius.append(r)
                continue
            if geometry.sphere is not None:
                a = b = np.zeros(3)
                r = float(geometry.sphere.radius)
            elif geometry.cylinder is not None:
                half = 0.5 * float(geometry.cylinder.length)
                a, b = np.array([0.0, 0.0, -half]), np.array([0.0, 0.0, half])
                r = float(geometry.cylinder.radius)
            elif geometry.box is not None:
                half_size = 0.5 * np.asarray(geometry.box.size, dtype=float)
                axis = int(np.argmax(half_size))
                a, b = np.zeros(3), np.zeros(3)
                a[axis], b[axis] = -half_size[axis], half_size[axis]
                r = float(np.linalg.norm(np.delete(half_size, axis)))
            else:
                skipped.append(name)
                continue
            start.append(frame[:3, :3] @ a + frame[:3, 3])
            end.append(frame[:3, :3] @ b + frame[:3, 3])
            radius.append(r)
    shape = (len(radius), 3)
    return BaseCapsules(_readonly(np.array(start, dtype=float).reshape(shape)),
                        _readonly(np.array(end, dtype=float).reshape(shape)),
                        _readonly(np.array(radius, dtype=float)), tuple(sorted(set(skipped))))


class _ChainSpec:
    """What :class:`ArmModel` needs from a URDF, found by walking its link tree."""

    def __init__(self, robot, base_link, tip_link):
        self.robot_name = robot.name
        joints = list(robot.joints)
        link_names = [link.name for link in robot.links]
        self.links_by_name = {link.name: link for link in robot.links}
        if not link_names:
            raise ValueError('URDF has no links')
        parent_joint = {}
        for joint in joints:
            for end in (joint.parent, joint.child):
                if end not in self.links_by_name:
                    raise ValueError(f'URDF joint {joint.name!r} refers to unknown link {end!r}')
            if joint.child in parent_joint:
                raise ValueError(f'URDF link {joint.child!r} has two parent joints (not a tree)')
            parent_joint[joint.child] = joint
        self.parent_joint = parent_joint
        self.children = {name: [] for name in link_names}
        for joint in joints:
            self.children[joint.parent].append(joint)

        if base_link is None:
            roots = [name for name in link_names if name not in parent_joint]
            if len(roots) != 1:
                raise ValueError(f'URDF must have exactly one root link, found {roots}')
            base_link = roots[0]
        elif base_link not in self.links_by_name:
            raise ValueError(f'unknown base_link {base_link!r}; links: {link_names}')
        if tip_link is None:
            tip_link = self._auto_tip(base_link)
        elif tip_link not in self.links_by_name:
            raise ValueError(f'unknown tip_link {tip_link!r}; links: {link_names}')
        self.base_link = base_link
        self.tip_link = tip_link
        path = self._path(base_link, tip_link)
        if path is None:
            raise ValueError(f'tip_link {tip_link!r} is not a descendant of base_link '
                             f'{base_link!r}')
        for joint in path:
            if joint.type not in _MOVABLE_TYPES + ('fixed',):
                raise ValueError(f'joint {joint.name!r} on the chain has unsupported type '
                                 f'{joint.type!r} '
                                 '(only revolute, continuous and fixed)')
        movable = [joint for joint in path if joint.type in _MOVABLE_TYPES]
        if len(movable) != N_JOINTS:
            raise ValueError(f'the chain {base_link!r} -> {tip_link!r} has {len(movable)} '
                             'revolute/continuous '
                             f'joints, expected exactly {N_JOINTS}')
        self.path = path
        self.movable = movable

    def _path(self, base, tip):
        """Joints from base to tip, or None when tip does not descend from base."""
        path = []
        link = tip
        while link != base:
            joint = self.parent_joint.get(link)
            if joint is None:
                return None
            path.append(joint)
            link = joint.parent
        return path[::-1]

    def _auto_tip(self, base):
        """Return the end of the unique chain with 7 movable joints below ``base``."""
        leaves = []
        stack = [base]
        while stack:
            link = stack.pop()
            kids = self.children[link]
            if not kids:
                leaves.append(link)
            stack.extend(joint.child for joint in kids)
        candidates = []
        for leaf in leaves:
            path = self._path(base, leaf)
            if sum(joint.type in _MOVABLE_TYPES for joint in path) == N_JOINTS and all(
                    joint.type in _MOVABLE_TYPES + ('fixed',) for joint in path):
                candidates.append(path)
        if not candidates:
            raise ValueError(f'URDF has no serial chain of exactly {N_JOINTS} revolute/continuous '
                             'joints '
                             f'below {base!r} (pass base_link/tip_link to choose one)')
        movable_sets = {tuple(j.name for j in path if j.type in _MOVABLE_TYPES)
                        for path in candidates}
        if len(movable_sets) > 1:
            raise ValueError(f'URDF has several {N_JOINTS}-joint chains below {base!r}: pass '
                             'tip_link '
                             f'(candidate tips: {sorted(path[-1].child for path in candidates)})')
        # Leaves reached through the same 7 joints differ only by fixed branches after the last
        # movable joint: the tip is the end of their common path.
        common = candidates[0]
        for path in candidates[1:]:
            n = 0
            while n < min(len(common), len(path)) and common[n] is path[n]:
                n += 1
            common = common[:n]
        return common[-1].child

    def rigid_links(self):
        """
        Map every link below the base that is rigid in a chain link to (index, offset).

        The offset is the constant transform from the frame of chain link ``index`` to the link.
        Links hanging off the chain through a movable joint are not included.
        """
        chain_joint_names = {joint.name: k + 1 for k, joint in enumerate(self.movable)}
        result = {self.base_link: (0, np.eye(4))}
        stack = [self.base_link]
        while stack:
            link = stack.pop()
            index, offset = result[link]
            for joint in self.children[link]:
                if joint.type == 'fixed':
                    result[joint.child] = (index, offset @ _as_transform(joint.origin))
                elif chain_joint_names.get(joint.name) == index + 1:
                    result[joint.child] = (index + 1, np.eye(4))
                else:
                    continue
                stack.append(joint.child)
        return result


class _MeshReader:
    """
    Vertices of a URDF's collision meshes (read with trimesh, once per file and scale).

    ``vertices(mesh)`` returns the (N, 3) vertices in the mesh element's frame (its scale
    applied), or None when the file cannot be found or read (``unread`` lists those files).
    """

    def __init__(self, urdf_dir: Path):
        self.urdf_dir = urdf_dir
        self.unread: list[str] = []
        self._cache = {}

    def vertices(self, mesh):
        scale = np.ones(3) if mesh.scale is None \
            else np.broadcast_to(np.asarray(mesh.scale, float), (3,))
        key = (mesh.filename, tuple(scale))
        if key not in self._cache:
            self._cache[key] = self._read(mesh.filename, scale)
        return self._cache[key]

    def _read(self, filename, scale):
        import trimesh
        import yourdfpy
        path = Path(yourdfpy.filename_handler_magic(filename, dir=str(self.urdf_dir)))
        try:
            loaded = trimesh.load(str(path), force='mesh') if path.is_file() else None
            vertices = None if loaded is None else np.asarray(loaded.vertices, dtype=np.float64)
        except Exception:   # an unreadable file is reported like a missing one
            vertices = None
        if vertices is None or vertices.ndim != 2 or len(vertices) == 0 \
                or not np.isfinite(vertices).all():
            self.unread.append(str(filename))
            return None
        return vertices * scale


def _load_urdf(path):
    try:
        import yourdfpy
    except ImportError as error:  # pragma: no cover - yourdfpy is a declared dependency
        raise ImportError('mvee_avoidance.core.geometry.kinematics needs yourdfpy') from error
    path = Path(path)
    if not path.is_file():
        raise ValueError(f'URDF file not found: {str(path)!r}')
    try:
        urdf = yourdfpy.URDF.load(str(path), build_scene_graph=False,
                                  build_collision_scene_graph=False,
                                  load_meshes=False, load_collision_meshes=False)
    except Exception as error:
        raise ValueError(
            f'cannot parse URDF {str(path)!r}: {type(error).__name__}: {error}') from error
    return urdf.robot


def _positive_radius(value, name):
    try:
        radius = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a positive number of metres, got {value!r}') from None
    if not np.isfinite(radius) or radius <= 0.0:
        raise ValueError(f'{name} must be a positive finite number of metres, got {value!r}')
    return radius


class ArmModel:
    """
    A 7-DOF serial chain from a URDF: forward kinematics, robot skeleton and Jacobians.

    Build it with :meth:`from_urdf`. Methods taking ``q_or_fk`` accept either a configuration
    ``q`` (shape (7,), radians) or the :class:`ForwardKinematics` of one, so a control step can
    compute the forward kinematics once and reuse it.

    Attributes
    ----------
    name : str
        The URDF robot name.
    base_link, tip_link : str
        The chain's ends; the world frame is ``base_link``'s frame.
    joint_names : tuple of str, length 7
        Movable joints in chain order.
    link_names : tuple of str, length 8
        Name of the chain link of index 0..7.
    chain_link_names : tuple of str
        Every link a method accepts by name (chain links and links fixed to them).
    joint_limits : JointLimits
        Position, velocity and effort limits.
    tool_offset : ndarray, shape (3,)
        Tool point in the tip link frame, metres.
    n_segments : int
        Number S of skeleton segments.
    segment_radii : ndarray, shape (S,)
        Capsule radius of each skeleton segment, metres.
    segment_link_indices : ndarray of int, shape (S,)
        Link index each skeleton segment is rigid in.
    radius_sources : tuple of str, length S
        Where each segment radius comes from: 'override' (``radii``), 'primitives' (sphere /
        cylinder collision elements), 'mesh' (fitted to the collision meshes' vertices) or
        'default' (``default_radius``).
    unread_meshes : tuple of str
        Collision mesh files named by the URDF that could not be found or read.
    base_capsules : BaseCapsules
        Capsules bounding the collision geometry of the links that never move (the base and
        what is fixed to it), base frame: what the perception self-filter removes besides the
        skeleton.

    """

    def __init__(self, spec: _ChainSpec, default_radius=0.05, radii=None, tool_offset=None,
                 fit_meshes=True):
        self.name = spec.robot_name
        self._construction = (spec, default_radius, fit_meshes)
        self.base_link = spec.base_link
        self.tip_link = spec.tip_link
        self.joint_names = tuple(joint.name for joint in spec.movable)
        self.tool_offset = _readonly(np.zeros(3) if tool_offset is None
                                     else finite_array(tool_offset, 'tool_offset', (3,)).copy())
        default_radius = _positive_radius(default_radius, 'default_radius')

        # Constant transform from each link of index k-1 to joint k's frame (fixed joints folded),
        # and the tip's constant offset from link 7.
        before_joint = np.empty((N_JOINTS, 4, 4))
        axes = np.empty((N_JOINTS, 3))
        link_names = [spec.base_link]
        accumulated = np.eye(4)
        k = 0
        for joint in spec.path:
            accumulated = accumulated @ _as_transform(joint.origin)
            if joint.type in _MOVABLE_TYPES:
                axis = np.array([1.0, 0.0, 0.0]) if joint.axis is None \
                    else np.asarray(joint.axis, float)
                norm = np.linalg.norm(axis)
                if not np.isfinite(norm) or norm < 1e-12:
                    raise ValueError(f'joint {joint.name!r} has a zero or non-finite axis {axis}')
                axes[k] = axis / norm
                before_joint[k] = accumulated
                accumulated = np.eye(4)
                link_names.append(joint.child)
                k += 1
        self.link_names = tuple(link_names)
        self._axes_local = axes
        tip_from_link7 = accumulated
        self._tool_from_link7 = tip_from_link7 @ _translation(self.tool_offset)

        # Rodrigues, premultiplied by the constant transform C_k to joint k:
        #   C_k R(q) = C_k (I + K^2) + sin(q) C_k K - cos(q) C_k K^2,
        # so every joint step of a configuration is one (1, sin, cos)-weighted sum of 3 constant
        # 4x4 matrices per joint: a single batched matmul.
        skews = np.array([_skew(a) for a in axes])
        basis = np.zeros((N_JOINTS, 3, 4, 4))
        basis[:, 0] = before_joint
        basis[:, 0, :3, :3] += before_joint[:, :3, :3] @ skews @ skews
        basis[:, 1, :3, :3] = before_joint[:, :3, :3] @ skews
        basis[:, 2, :3, :3] = -(before_joint[:, :3, :3] @ skews @ skews)
        self._step_basis = basis.reshape(N_JOINTS, 3, 16)
        self._coef_template = np.ones((N_JOINTS, 1, 3))
        self._transforms_template = np.zeros((N_JOINTS + 1, 4, 4))
        self._transforms_template[0] = np.eye(4)
        # Jacobian helpers (Levi-Civita contractions, see _jacobians) and the column masks.
        eps = np.zeros((3, 3, 3))
        eps[0, 1, 2] = eps[1, 2, 0] = eps[2, 0, 1] = 1.0
        eps[0, 2, 1] = eps[2, 1, 0] = eps[1, 0, 2] = -1.0
        self._eps_cab = np.transpose(eps, (2, 0, 1)).reshape(9, 3)
        self._eps_bca = np.transpose(eps, (1, 2, 0)).reshape(9, 3)
        self._column_masks = (np.arange(1, N_JOINTS + 1)[None, :]
                              <= np.arange(N_JOINTS + 1)[:, None]).astype(np.float64)

        self.joint_limits = self._limits(spec.movable)
        self._fixed_reach = None

        rigid = spec.rigid_links()
        self._link_lookup = {name: (index, offset) for name, (index, offset) in rigid.items()}
        self.chain_link_names = tuple(rigid)
        urdf_dir = getattr(spec, 'urdf_dir', None)
        meshes = _MeshReader(urdf_dir) if fit_meshes and urdf_dir is not None else None
        self.base_capsules = _fixed_capsules(spec, rigid, meshes)

        self._build_skeleton(before_joint, spec, rigid, default_radius, radii, meshes)
        self.unread_meshes = () if meshes is None else tuple(sorted(set(meshes.unread)))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(cls, path, base_link=None, tip_link=None, default_radius=0.05, radii=None,
                  tool_offset=None, fit_meshes=True) -> 'ArmModel':
        """
        Load the 7-joint serial chain of a URDF (mesh files only for collision meshes).

        Parameters
        ----------
        path : str or Path
            The URDF file.
        base_link, tip_link : str, optional
            Chain ends. By default the URDF root and the end of the unique chain with exactly 7
            revolute/continuous joints (fixed joints before, between and after are folded into
            constant transforms; fixed links after the last joint are followed while unambiguous).
        default_radius : float
            Capsule radius (metres) of skeleton segments whose links have no sphere, cylinder
            or readable mesh collision geometry.
        radii : sequence of float (S,) or mapping, optional
            Override segment radii (metres): one per segment (0 or None = keep the URDF's), or
            a mapping from a segment's link (name or index) to its radius.
        tool_offset : array_like, shape (3,), optional
            Tool point in the tip link frame, metres (default: the tip link origin).
        fit_meshes : bool
            Size a segment whose links have only mesh collision geometry to enclose every
            vertex of those meshes (the segment's axis stays between its joint origins), and
            bound mesh links of the base with fitted capsules. False: such segments get
            ``default_radius`` and base meshes are skipped, as without the mesh files.

        Raises
        ------
        ValueError
            Missing or unparsable file, no unique 7-joint chain, unknown link, inconsistent
            collision radii, bad radii or tool offset.

        """
        robot = _load_urdf(path)
        spec = _ChainSpec(robot, base_link, tip_link)
        spec.urdf_dir = Path(path).resolve().parent
        return cls(spec, default_radius=default_radius, radii=radii, tool_offset=tool_offset,
                   fit_meshes=fit_meshes)

    def with_radii(self, radii) -> 'ArmModel':
        """Copy the arm with segment radii overridden (``radii`` as in :meth:`from_urdf`)."""
        spec, default_radius, fit_meshes = self._construction
        return ArmModel(spec, default_radius=default_radius, radii=radii,
                        tool_offset=self.tool_offset, fit_meshes=fit_meshes)

    @staticmethod
    def _limits(movable):
        lower, upper, velocity, effort = (np.full(N_JOINTS, np.inf) for _ in range(4))
        lower = -lower
        for k, joint in enumerate(movable):
            limit = joint.limit
            if joint.type == 'revolute':
                if limit is None or limit.lower is None or limit.upper is None:
                    raise ValueError(f'revolute joint {joint.name!r} has no position limits')
                lower[k], upper[k] = float(limit.lower), float(limit.upper)
                if not lower[k] <= upper[k]:
                    raise ValueError(f'joint {joint.name!r} has lower limit {lower[k]} > upper '
                                     f'{upper[k]}')
            if limit is not None:
                if limit.velocity is not None and float(limit.velocity) > 0:
                    velocity[k] = float(limit.velocity)
                if limit.effort is not None and float(limit.effort) > 0:
                    effort[k] = float(limit.effort)
        return JointLimits(*(_readonly(a) for a in (lower, upper, velocity, effort)))

    def _build_skeleton(self, before_joint, spec, rigid, default_radius, radii, meshes):
        # p_{k+1} - p_k = R_k t_{k+1}: the distance between consecutive joint origins is
        # configuration independent, so coincident groups are fixed at load time.
        gaps = np.linalg.norm(before_joint[1:, :3, 3], axis=1)
        group_starts = [0] + [k + 1 for k in range(N_JOINTS - 1) if gaps[k] > _COINCIDENT_TOL]
        group_ends = group_starts[1:] + [N_JOINTS]
        # A segment starts at a group of coincident joints and is rigid in the link moved by the
        # group's last joint.
        link_index = np.array(group_ends, dtype=np.intp)
        self._group_starts = np.array(group_starts, dtype=np.intp)
        self.n_segments = len(group_starts)
        self.segment_link_indices = _readonly(link_index)

        overrides = self._radius_overrides(radii)
        segment_radii = np.empty(self.n_segments)
        sources = []
        zero = None
        for s, index in enumerate(link_index):
            if s in overrides:
                segment_radii[s] = overrides[s]
                sources.append('override')
                continue
            found, mesh_points = [], []
            for name, (link_idx, offset) in rigid.items():
                if link_idx != index:
                    continue
                for collision in spec.links_by_name[name].collisions or ():
                    geometry = collision.geometry
                    for shape in (geometry.sphere, geometry.cylinder):
                        if shape is not None:
                            found.append((name, float(shape.radius)))
                    if geometry.mesh is not None and meshes is not None:
                        vertices = meshes.vertices(geometry.mesh)
                        if vertices is not None:
                            frame = offset @ _as_transform(collision.origin)
                            mesh_points.append(vertices @ frame[:3, :3].T + frame[:3, 3])
            if not found and mesh_points:
                # the segment's ends in its link's frame (constant: the segment is rigid in it)
                zero = self.forward(np.zeros(N_JOINTS)) if zero is None else zero
                ends = np.vstack(
                    [zero.joint_positions[self._group_starts], zero.tool_point[None]])[s:s + 2]
                link = zero.link_transforms[index]
                local = (ends - link[:3, 3]) @ link[:3, :3]
                segment_radii[s] = _positive_radius(segment_radius(np.vstack(mesh_points), *local),
                                                    f'mesh-fitted radius of skeleton segment {s}')
                sources.append('mesh')
                continue
            if not found:
                segment_radii[s] = default_radius
                sources.append('default')
                continue
            values = np.array([r for _, r in found])
            if values.max() - values.min() > _RADIUS_TOL:
                raise ValueError(f'inconsistent capsule radii for skeleton segment {s} (link '
                                 f'index {index}): {found}; pass radii= to choose')
            segment_radii[s] = _positive_radius(values[0], f'collision radius of {found[0][0]!r}')
            sources.append('primitives')
        self.segment_radii = _readonly(segment_radii)
        self.radius_sources = tuple(sources)

    def _radius_overrides(self, radii):
        if radii is None:
            return {}
        if isinstance(radii, Mapping):
            overrides = {}
            for key, value in radii.items():
                index = self.link_index(key)
                segments = np.flatnonzero(self.segment_link_indices == index)
                if segments.size == 0:
                    links = [self.link_names[i] for i in self.segment_link_indices]
                    raise ValueError(f'radii key {key!r} (link index {index}) is not the link of '
                                     'any skeleton '
                                     f'segment; segment links: {links}')
                for s in segments:
                    overrides[int(s)] = _positive_radius(value, f'radii[{key!r}]')
            return overrides
        if np.shape(radii) != (self.n_segments,):
            raise ValueError(f'radii must have shape ({self.n_segments},) (one per skeleton '
                             'segment), '
                             f'got {np.shape(radii)}')
        # None and 0 keep the URDF's radius (0 because a ROS double array cannot hold None)
        return {s: _positive_radius(v, f'radii[{s}]')
                for s, v in enumerate(radii) if v is not None and v != 0}

    # ------------------------------------------------------------------ inputs
    def link_index(self, link) -> int:
        """Index 0..7 of a link given by name (any link rigid in the chain) or by index."""
        if isinstance(link, str):
            entry = self._link_lookup.get(link)
            if entry is None:
                raise ValueError(f'unknown link {link!r}; links on the chain: '
                                 f'{list(self.chain_link_names)}')
            return entry[0]
        if isinstance(link, numbers.Integral) and not isinstance(link, (bool, np.bool_)):
            if 0 <= link <= N_JOINTS:
                return int(link)
            raise ValueError(f'link index must be in 0..{N_JOINTS}, got {link}')
        raise ValueError(f'link must be a link name or an index in 0..{N_JOINTS}, got {link!r}')

    @staticmethod
    def _check_q(q):
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (N_JOINTS,):
            raise ValueError(f'q must have shape ({N_JOINTS},), got {q.shape}')
        if not np.isfinite(q).all():
            raise ValueError(f'q must be finite, got {q}')
        return q

    def _fk(self, q_or_fk) -> ForwardKinematics:
        if isinstance(q_or_fk, ForwardKinematics):
            return q_or_fk
        return self.forward(q_or_fk)

    # ------------------------------------------------------------------ forward kinematics
    def forward(self, q) -> ForwardKinematics:
        """
        Forward kinematics of configuration ``q`` (shape (7,), radians).

        Returns
        -------
        ForwardKinematics
            Link transforms (8,4,4), joint origins and axes (7,3), tool transform and point.

        """
        q = self._check_q(q).copy()
        coef = self._coef_template.copy()
        np.sin(q, out=coef[:, 0, 1])
        np.cos(q, out=coef[:, 0, 2])
        transforms = self._transforms_template.copy()
        transforms[1:] = (coef @ self._step_basis).reshape(N_JOINTS, 4, 4)
        # Inclusive prefix product T_k = A_1 ... A_k in log2(7) = 3 batched steps.
        for offset in (1, 2, 4):
            transforms[1 + offset:] = transforms[1:-offset] @ transforms[1 + offset:]
        tool = transforms[N_JOINTS] @ self._tool_from_link7
        # A joint's axis is fixed by its own rotation, so the child frame maps it to the world.
        axes = (transforms[1:, :3, :3] @ self._axes_local[:, :, None])[:, :, 0]
        _readonly(transforms)
        _readonly(tool)
        return ForwardKinematics(q=_readonly(q), link_transforms=transforms,
                                 joint_positions=transforms[1:, :3, 3], joint_axes=_readonly(axes),
                                 tool_transform=tool, tool_point=tool[:3, 3])

    def joint_positions(self, q_or_fk) -> np.ndarray:
        """Joint origins in the world frame, shape (7,3), metres."""
        return self._fk(q_or_fk).joint_positions

    def joint_axes(self, q_or_fk) -> np.ndarray:
        """Return unit joint axes in the world frame, shape (7,3)."""
        return self._fk(q_or_fk).joint_axes

    def tool_point(self, q_or_fk) -> np.ndarray:
        """Tool point (tip link origin plus ``tool_offset``), shape (3,), metres."""
        return self._fk(q_or_fk).tool_point

    def tool_transform(self, q_or_fk) -> np.ndarray:
        """Tool pose, shape (4,4) (tip link orientation, origin at the tool point)."""
        return self._fk(q_or_fk).tool_transform

    def link_transform(self, q_or_fk, link) -> np.ndarray:
        """Pose of a link frame (name or index) in the world frame, shape (4,4)."""
        if isinstance(link, str):
            self.link_index(link)
            index, offset = self._link_lookup[link]
            return self._fk(q_or_fk).link_transforms[index] @ offset
        return self._fk(q_or_fk).link_transforms[self.link_index(link)].copy()

    def skeleton(self, q_or_fk) -> RobotSkeleton:
        """Return the capsule segments at a configuration (a :class:`RobotSkeleton`)."""
        fk = self._fk(q_or_fk)
        points = np.empty((self.n_segments + 1, 3))
        points[:-1] = fk.joint_positions[self._group_starts]
        points[-1] = fk.tool_point
        _readonly(points)
        return RobotSkeleton(points=points, start=points[:-1], end=points[1:],
                             radius=self.segment_radii, link_index=self.segment_link_indices)

    # ------------------------------------------------------------------ Jacobians
    def point_jacobian(self, q_or_fk, link, point) -> np.ndarray:
        """
        Position Jacobian of a world point rigidly attached to ``link``, shape (3,7).

        Column k is ``z_k x (point - p_k)`` for joints k up to the link's index, zero beyond.

        Parameters
        ----------
        q_or_fk : array_like (7,) or ForwardKinematics
            Joint positions (rad), or their forward kinematics.
        link : str or int
            Link name or index 0..7.
        point : array_like, shape (3,)
            The point in the world frame, metres.

        """
        index = self.link_index(link)
        point = finite_array(point, 'point', (3,))
        return self._jacobians(self._fk(q_or_fk), self._column_masks[index:index + 1],
                               point[None])[0]

    def point_jacobians(self, q_or_fk, link_indices, points) -> np.ndarray:
        """
        Position Jacobians of M world points, each rigid in its link, in one call.

        Parameters
        ----------
        q_or_fk : array_like (7,) or ForwardKinematics
            Joint positions (rad), or their forward kinematics.
        link_indices : array_like of int, shape (M,)
            Link index 0..7 of each point.
        points : array_like, shape (M, 3)
            The points in the world frame, metres.

        Returns
        -------
        ndarray, shape (M, 3, 7)

        """
        indices = np.asarray(link_indices)
        points = np.asarray(points, dtype=np.float64)
        if indices.ndim != 1 or indices.dtype.kind not in 'iu':
            raise ValueError('link_indices must be a 1-D integer array, got shape '
                             f'{indices.shape} dtype {indices.dtype}')
        if points.shape != (indices.shape[0], 3):
            raise ValueError(f'points must have shape ({indices.shape[0]}, 3), got {points.shape}')
        if not np.isfinite(points).all():
            raise ValueError('points must be finite')
        try:
            # take() rejects indices above 7; negative ones would wrap, so they are checked apart.
            masks = self._column_masks.take(indices, axis=0, mode='raise')
            if indices.size and indices.min() < 0:
                raise IndexError
        except IndexError:
            raise ValueError(f'link_indices must be in 0..{N_JOINTS}, got {indices}') from None
        return self._jacobians(self._fk(q_or_fk), masks, points)

    def tool_jacobian(self, q_or_fk) -> np.ndarray:
        """Position Jacobian of the tool point, shape (3,7)."""
        fk = self._fk(q_or_fk)
        return self._jacobians(fk, self._column_masks[N_JOINTS:], fk.tool_point[None])[0]

    def _jacobians(self, fk, masks, points):
        """Jacobians (M,3,7) of world points (M,3) given their column masks (M,7)."""
        # J[m, a, j] = (z_j x (x_m - p_j))_a = sum_c W[c, a, j] x_m[c] - (z_j x p_j)_a,
        # with W[c, a, j] = sum_b eps[a, b, c] z_j[b]: two small matmuls instead of a loop.
        z = fk.joint_axes
        weights = (self._eps_cab @ z.T).reshape(3, 3 * N_JOINTS)
        moments = (z[:, :, None] * fk.joint_positions[:, None, :]).reshape(N_JOINTS,
                                                                           9) @ self._eps_bca
        jac = (points @ weights).reshape(-1, 3, N_JOINTS)
        jac -= moments.T
        jac *= masks[:, None, :]
        return jac

    def reach_sphere(self) -> tuple[np.ndarray, float]:
        """
        Return the smallest sphere about a fixed joint origin that holds every skeleton axis point.

        Returns (center (3,), radius): the fixed origin and the stretched chain length after it,
        metres (add the largest segment radius for the capsule surfaces).
        """
        self.reach_margin(np.zeros(3))           # computes the fixed origins once
        origins, reach = self._fixed_reach
        k = int(np.argmin(reach))
        return origins[k].copy(), float(reach[k])

    def reach_margin(self, point) -> float:
        """
        How far inside the arm's reach a world point is, metres (negative: out of reach).

        A necessary condition only (joint limits and self-collision can still forbid a point
        with a positive margin): for every joint whose origin does not move (it lies on the
        axes of all joints before it), the point must be no farther from that origin than the
        stretched length of the chain after it. Returns the smallest such slack.
        """
        point = finite_array(point, 'point', (3,))
        if self._fixed_reach is None:
            rng = np.random.default_rng(0)
            samples = np.array(
                [self.joint_positions(self.random_configuration(rng)) for _ in range(8)])
            fixed = np.all(np.ptp(samples, axis=0) < 1e-9, axis=1)
            zero = self.forward(np.zeros(N_JOINTS))
            chain = np.vstack([zero.joint_positions, zero.tool_point[None]])
            lengths = np.linalg.norm(np.diff(chain, axis=0), axis=1)
            # stretched length from joint k to the tool
            reach_after = np.cumsum(lengths[::-1])[::-1]
            self._fixed_reach = (zero.joint_positions[fixed].copy(), reach_after[fixed].copy())
        origins, reach = self._fixed_reach
        return float(np.min(reach - np.linalg.norm(origins - point, axis=1)))

    # ------------------------------------------------------------------ helpers
    def random_configuration(self, rng: np.random.Generator) -> np.ndarray:
        """
        Return a uniform random configuration within the position limits.

        A uniform random configuration within the position limits ([-pi, pi] where
        unlimited).
        """
        lower = np.where(np.isfinite(self.joint_limits.lower), self.joint_limits.lower, -np.pi)
        upper = np.where(np.isfinite(self.joint_limits.upper), self.joint_limits.upper, np.pi)
        return rng.uniform(lower, upper)

    def __repr__(self):
        return (f'ArmModel({self.name!r}, {self.base_link!r} -> {self.tip_link!r}, '
                f'{self.n_segments} segments, radii {np.round(self.segment_radii, 4).tolist()})')


def with_segment_radii(model: ArmModel, radii) -> ArmModel:
    """
    ``model`` with the segment radii (S,) metres overridden where non-zero; empty = ``model``.

    The form of the nodes' ``segment_radii`` parameter: one value per skeleton segment, 0 keeps
    the URDF's radius. Raises ValueError on a wrong count or a negative or non-finite value.
    """
    if radii is None or len(radii) == 0:
        return model
    return model.with_radii(list(radii))
