"""
mvee_avoidance: skeleton-based obstacle modelling and MVEE reactive avoidance for a 7-DOF arm.

Layers, one direction only: ``core`` (pure numpy, no ROS) <- ``conversions`` (ROS messages <->
numpy) <- ``nodes`` (thin rclpy glue). ``sim`` is the pybullet stand-in for the arm and sensor.
"""
from pathlib import Path

__version__ = '0.1.0'


def package_file(folder: str, name: str) -> Path:
    """
    Return a file of the package's ``urdf/`` or ``config/``, from a source tree or colcon install.

    The source tree (beside this package) is looked at first, then the ament share directory.
    """
    here = Path(__file__).resolve().parent
    candidates = [here.parent / folder / name]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('mvee_avoidance')) / folder / name)
    except Exception:  # not installed through colcon/ament: the source tree is enough
        pass
    for path in candidates:
        if path.is_file():
            return path
    raise FileNotFoundError(f'{name} not found in ' + ', '.join(str(c) for c in candidates))


def default_urdf_path() -> Path:
    """Path of the default arm's URDF (urdf/mvee_arm.urdf), from a source tree or an install."""
    return package_file('urdf', 'mvee_arm.urdf')
