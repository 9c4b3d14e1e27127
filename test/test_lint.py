"""
The package, its tests, benchmarks and launch file pass flake8 and pydocstyle, as ament runs them.

flake8 as ament_flake8 (pycodestyle and pyflakes; line length 99, setup.cfg's ``[flake8]``): no
unused import, undefined name, redefinition, placeholder-less f-string, and the layout rules.
pydocstyle as ament_pep257 (setup.cfg's ``[pydocstyle]``: every pep257 check but ament's ignore
list D100-D107, D203, D212, D404, on every .py file): a one-line summary ending in a period on
the line after the opening quotes, a blank line before the rest, the closing quotes on a line of
their own, the imperative mood for functions, every documented parameter described.
"""
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ['mvee_avoidance', 'test', 'benchmarks', 'launch', 'setup.py']


def _run(tool, *paths, cwd=ROOT):
    return subprocess.run([sys.executable, '-m', tool, *paths], cwd=cwd, capture_output=True,
                          text=True)


def _flake8(*paths, cwd=ROOT):
    return _run('flake8', *paths, cwd=cwd)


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


def test_pep257_finds_nothing():
    result = _run('pydocstyle', *TARGETS)
    assert result.returncode == 0 and not result.stdout.strip(), result.stdout + result.stderr


def test_pep257_reports_what_it_should(tmp_path):
    # the check itself, with the project's settings: a test_*.py file (ament checks those too) with
    # a summary on the first line running on without a blank line or period, a function's summary
    # not in the imperative, a parameter without a description; a missing docstring is no finding
    (tmp_path / 'setup.cfg').write_text((ROOT / 'setup.cfg').read_text())
    (tmp_path / 'test_bad.py').write_text(
        '"""A module summary\nrunning on"""\n\n\n'
        'def f():\n    """Returns nothing."""\n\n\n'
        'def g(x):\n    """\n    Sum.\n\n    Parameters\n    ----------\n    x : int\n\n'
        '    """\n\n\n'
        'def h():\n    pass\n')
    result = _run('pydocstyle', 'test_bad.py', cwd=tmp_path)
    codes = set(re.findall(r'^\s+(D\d{3}):', result.stdout, re.MULTILINE))
    assert result.returncode != 0
    assert {'D205', 'D209', 'D213', 'D400', 'D401', 'D417'} <= codes, result.stdout
    assert not codes & {'D103', 'D212'}, result.stdout
