"""The package, its tests, benchmarks and launch file pass flake8 (pycodestyle and pyflakes, as
ament_flake8 runs them; the line length is setup.cfg's, 99 as ament_flake8's): no unused import,
undefined name, redefinition, placeholder-less f-string, and the layout rules."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ['mvee_avoidance', 'test', 'benchmarks', 'launch', 'setup.py']


def _flake8(*paths, cwd=ROOT):
    return subprocess.run([sys.executable, '-m', 'flake8', *paths], cwd=cwd, capture_output=True,
                          text=True)


def test_flake8_finds_nothing():
    result = _flake8(*TARGETS)
    assert result.returncode == 0 and not result.stdout.strip(), result.stdout + result.stderr


def test_flake8_reports_what_it_should(tmp_path):
    # the check itself, with the project's settings: a file with an unused import, an undefined
    # name, a line too long and a missing blank line fails with exactly those codes
    (tmp_path / 'setup.cfg').write_text((ROOT / 'setup.cfg').read_text())
    (tmp_path / 'bad.py').write_text('import os\n\ndef f():\n    return undefined_name\n'
                                     f'x = "{"y" * 130}"\n')
    result = _flake8('bad.py', cwd=tmp_path)
    codes = {line.split()[1] for line in result.stdout.splitlines()}
    assert result.returncode != 0
    assert {'F401', 'F821', 'E501', 'E302'} <= codes, result.stdout
