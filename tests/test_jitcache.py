"""jitcache.track: a cached kernel follows an edit of the module of the helper it links."""
import os
import subprocess
import sys
import textwrap

import pytest

numba = pytest.importorskip("numba")

KERNEL = textwrap.dedent("""
    import numba, helper
    from spherevs import jitcache
    h = numba.njit(helper.h)
    def k(x):
        return h(x)
    k = numba.njit(cache=True)(k)
    if TRACK:
        jitcache.track(k, helper)
    print(k(1.0))
""")


def _run(tmp_path, track):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join([str(tmp_path)] + sys.path))
    (tmp_path / "kern.py").write_text("TRACK = %s\n" % track + KERNEL)
    out = subprocess.run([sys.executable, str(tmp_path / "kern.py")], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return float(out.stdout.split()[-1])


@pytest.mark.parametrize("track", [True, False])
def test_edit_of_a_linked_helper(tmp_path, track):
    (tmp_path / "helper.py").write_text("def h(x):\n    return x + 1.0\n")
    assert _run(tmp_path, track) == 2.0
    assert _run(tmp_path, track) == 2.0                    # (from the cache)
    (tmp_path / "helper.py").write_text("def h(x):\n    return x + 2.0\n")
    # numba alone keeps the stale machine code; tracked, the kernel is compiled again
    assert _run(tmp_path, track) == (3.0 if track else 2.0)
