"""
Analytic depth images of capsules (exact ray casting in numpy), for tests of perception.

Independent of the package's perception code: each pixel's ray is intersected in closed form
with every capsule (infinite cylinder clipped to the segment, plus the two end spheres), so the
tests can compare what perception recovers against the exact scene.
"""
import numpy as np

__all__ = ['render_capsules', 'distance_to_capsules']


def _ray_sphere(rays, center, radius):
    """Smallest t > 0 with |t r - c| = radius for rays r (N, 3); inf where missed."""
    a = np.einsum('ij,ij->i', rays, rays)
    b = -2.0 * rays @ center
    c = center @ center - radius * radius
    disc = b * b - 4 * a * c
    t = np.full(rays.shape[0], np.inf)
    hit = disc >= 0
    root = (-b[hit] - np.sqrt(disc[hit])) / (2 * a[hit])
    t[hit] = np.where(root > 0, root, np.inf)
    return t


def _ray_cylinder(rays, a, b, radius):
    """Smallest t > 0 on the finite cylinder side of segment [a, b]; inf where missed."""
    axis = b - a
    length = np.linalg.norm(axis)
    t = np.full(rays.shape[0], np.inf)
    if length == 0:
        return t
    e = axis / length
    r_perp = rays - np.outer(rays @ e, e)
    a_perp = a - (a @ e) * e
    qa = np.einsum('ij,ij->i', r_perp, r_perp)
    qb = -2.0 * r_perp @ a_perp
    qc = a_perp @ a_perp - radius * radius
    disc = qb * qb - 4 * qa * qc
    hit = (disc >= 0) & (qa > 1e-15)
    root = np.full(rays.shape[0], np.inf)
    root[hit] = (-qb[hit] - np.sqrt(disc[hit])) / (2 * qa[hit])
    finite_root = np.where(hit, root, 0.0)
    along = (finite_root[:, None] * rays - a) @ e
    ok = hit & (root > 0) & (along >= 0) & (along <= length)
    t[ok] = root[ok]
    return t


def render_capsules(intrinsics, extrinsics, capsules, background=np.nan):
    """
    Depth image of capsules seen by a pinhole camera.

    Parameters
    ----------
    intrinsics : CameraIntrinsics
        The camera's intrinsics.
    extrinsics : CameraExtrinsics
        Camera pose in the world.
    capsules : list of (a (3,), b (3,), radius)
        World-frame capsules.
    background : float or (H, W) array
        Depth where no capsule is hit (NaN = no reading).

    Returns
    -------
    depth : (H, W) float32, metres (z along the optical axis)
    hit : (H, W) int, index of the capsule seen, -1 = background

    """
    h, w = intrinsics.height, intrinsics.width
    rays = intrinsics.rays.reshape(-1, 3)          # z component 1: the ray parameter is the depth
    best = np.full(rays.shape[0], np.inf)
    index = np.full(rays.shape[0], -1)
    for k, (a, b, radius) in enumerate(capsules):
        a_c = extrinsics.to_camera(np.asarray(a, dtype=float))
        b_c = extrinsics.to_camera(np.asarray(b, dtype=float))
        t = np.minimum(_ray_cylinder(rays, a_c, b_c, radius),
                       np.minimum(_ray_sphere(rays, a_c, radius), _ray_sphere(rays, b_c, radius)))
        closer = t < best
        best[closer] = t[closer]
        index[closer] = k
    depth = np.broadcast_to(np.asarray(background, dtype=np.float64), (h, w)).reshape(-1).copy()
    seen = np.isfinite(best)
    depth[seen] = best[seen]
    return depth.reshape(h, w).astype(np.float32), index.reshape(h, w)


def distance_to_capsules(points, capsules):
    """Signed distance of points (N, 3) to the union of capsules, shape (N,) (brute force)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    best = np.full(points.shape[0], np.inf)
    for a, b, radius in capsules:
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        axis = b - a
        length2 = axis @ axis
        t = np.zeros(points.shape[0]) if length2 == 0 \
            else np.clip((points - a) @ axis / length2, 0, 1)
        d = np.linalg.norm(points - (a + t[:, None] * axis), axis=1) - radius
        best = np.minimum(best, d)
    return best
