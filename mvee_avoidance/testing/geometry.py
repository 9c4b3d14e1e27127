"""Random geometry for tests: rotations drawn uniformly."""
import numpy as np

__all__ = ['random_rotation']


def random_rotation(rng) -> np.ndarray:
    """
    (3, 3) a rotation matrix drawn uniformly (Haar measure).

    the QR decomposition of a Gaussian matrix, its columns' signs fixed by R's diagonal, one column
    flipped if that gave a reflection.
    """
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0.0:
        q[:, 0] = -q[:, 0]
    return q
