"""dashsim imports and simulates with jax (and volren, which needs jax) unavailable; a
serial sweep imports no Dask."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import contextlib
import io
import sys

class Block:
    # refuse jax and volren and anything under them
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('jax', 'jaxlib', 'volren'):
            raise ImportError(f'blocked for this test: {name}')
        return None

sys.meta_path.insert(0, Block())
try:
    import jax
except ImportError:
    pass
else:
    raise SystemExit('the blocker did not work')

import numpy as np
import dashsim
from dashsim import cli, cluster, experiment, results  # every module, not just the package
r = dashsim.simulate(dashsim.FrameWork.from_cycles(np.full((4, 4), 1000)), 4, 'task-queue')
r.check()
with contextlib.redirect_stdout(io.StringIO()):  # a serial sweep: no Dask either
    assert cli.main(['sweep', 'synthetic:16', '--P', '1,2', '--no-progress']) == 0
bad = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'volren', 'dask', 'distributed'))
assert not bad, bad
print('ok', r.frame_cycles)
"""


def test_import_without_jax():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok ")


def test_no_module_mentions_jax_or_volren_imports():
    for f in (ROOT / "dashsim").glob("*.py"):
        for line in f.read_text().splitlines():
            s = line.strip()
            assert not (s.startswith(("import ", "from ")) and ("jax" in s or "volren" in s)), (f, s)
