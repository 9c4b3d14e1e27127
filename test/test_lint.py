"""The package, its tests and benchmarks pass pyflakes: no unused import, undefined name,
redefinition or placeholder-less f-string (the checks that find bugs, not style)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_pyflakes_finds_nothing():
    result = subprocess.run([sys.executable, '-m', 'pyflakes', 'mvee_avoidance', 'test', 'benchmarks', 'setup.py'],
                            cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0 and not result.stdout.strip(), result.stdout + result.stderr
