"""colcon build installs the package where `ros2 run` looks, and an installed executable starts."""
import configparser
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def console_scripts():
    text = (ROOT / 'setup.py').read_text()
    return re.findall(r"'([a-z_]+) = mvee_avoidance[.a-z_]+:main'", text)


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    colcon = Path(sys.executable).with_name('colcon')
    assert colcon.exists(), f'colcon is not installed beside {sys.executable} (requirements.txt)'
    work = tmp_path_factory.mktemp('colcon')
    source = work / 'src' / 'mvee_avoidance'
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        '.venv*', '.git', 'build', 'install', 'log', 'results', '__pycache__', '*.egg-info'))
    result = subprocess.run(
        [str(colcon), 'build', '--base-paths', str(work / 'src'), '--build-base',
         str(work / 'build'), '--install-base', str(work / 'install')],
        cwd=work, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return work / 'install'


def test_install_layout_matches_ros2_run(colcon_install):
    lib = colcon_install / 'mvee_avoidance' / 'lib' / 'mvee_avoidance'
    scripts = console_scripts()
    assert scripts, 'setup.py declares no console scripts'
    for name in scripts:
        assert (lib / name).is_file() and os.access(lib / name, os.X_OK), f'{name} not in {lib}'
    share = colcon_install / 'mvee_avoidance' / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'mvee_avoidance').is_file()
    assert (share / 'mvee_avoidance' / 'package.xml').is_file()
    assert (share / 'mvee_avoidance' / 'urdf' / 'mvee_arm.urdf').is_file()
    for name in ('sim.yaml', 'perception.yaml', 'controller.yaml'):
        if (ROOT / 'config' / name).exists():
            assert (share / 'mvee_avoidance' / 'config' / name).is_file()
    launch_file = share / 'mvee_avoidance' / 'launch' / 'mvee_sim.launch.py'
    assert launch_file.is_file()
    compile(launch_file.read_text(), str(launch_file), 'exec')   # no `launch` on PyPI to run it
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / 'setup.cfg')
    assert cfg['install']['install_scripts'] == '$base/lib/mvee_avoidance'


def test_installed_executable_starts(colcon_install):
    exe = colcon_install / 'mvee_avoidance' / 'lib' / 'mvee_avoidance' / 'arm_info'
    env = dict(os.environ)
    site = next((colcon_install / 'mvee_avoidance' / 'lib').glob('python3*/site-packages'))
    env['PYTHONPATH'] = f'{site}{os.pathsep}' + env.get('PYTHONPATH', '')
    env['AMENT_PREFIX_PATH'] = str(colcon_install / 'mvee_avoidance')
    result = subprocess.run([str(exe)], env=env, cwd=colcon_install, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    # the installed executable finds the installed URDF (share/) and reports the zero-pose tool
    # point
    assert 'share/mvee_avoidance/urdf/mvee_arm.urdf' in result.stdout
    assert re.search(r'tool point at zero pose: \[0\.000, 0\.000, 0\.899\]', result.stdout), \
        result.stdout
