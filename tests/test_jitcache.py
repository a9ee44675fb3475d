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


NOTICES = textwrap.dedent("""
    import numba
    from spherevs import jitcache
    seen = []
    jitcache.notify_compiles(lambda name, s: seen.append((name, s)))
    h = numba.njit(lambda x: x + 1.0)
    def k(x):
        return h(x) * 2.0
    k = jitcache.track(numba.njit(cache=True)(k))
    assert k(1.0) == 4.0 and k(2.0) == 6.0
    print(repr([(n, s is None) for n, s in seen]), min([s for n, s in seen if s is not None] or [1.0]) > 0)
""")


def test_compile_notices_only_for_a_real_compile(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=os.pathsep.join([str(tmp_path)] + sys.path))
    (tmp_path / "kern.py").write_text(NOTICES)
    runs = [subprocess.run([sys.executable, str(tmp_path / "kern.py")], env=env, capture_output=True, text=True,
                           timeout=120) for _ in range(2)]
    assert [r.returncode for r in runs] == [0, 0], runs[0].stderr + runs[1].stderr
    # the first process compiles k once (its helper h inside it, not told apart); the second loads it
    assert runs[0].stdout.split("\n")[0] == "[('__main__.k', True), ('__main__.k', False)] True"
    assert runs[1].stdout.split("\n")[0] == "[] True"


@pytest.mark.skipif(sys.platform == "win32", reason="a pseudo-terminal")
@pytest.mark.parametrize("tty", [True, False])
def test_command_line_tells_of_compiles_on_a_terminal_only(tmp_path, tty):
    import pty
    script = ("from spherevs import cli, jitcache\n"
              "cli._compile_notices()\n"
              "import numba\n"
              "jitcache.listen()\n"
              "print(numba.njit(lambda x: x + 1.0)(1.0))\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    if tty:
        main, sub = pty.openpty()
        p = subprocess.Popen([sys.executable, "-c", script], env=env, stdin=subprocess.DEVNULL,
                             stdout=subprocess.PIPE, stderr=sub)
        os.close(sub)
        out, chunks = p.communicate(timeout=120)[0], []
        while True:
            try:
                b = os.read(main, 4096)
            except OSError:
                break
            if not b:
                break
            chunks.append(b)
        os.close(main)
        err = b"".join(chunks).decode()
    else:
        p = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, timeout=120)
        out, err = p.stdout, p.stderr.decode()
    assert p.returncode == 0 and out.decode().strip() == "2.0"
    lines = [ln.replace("\x1b[2K", "").strip() for ln in err.splitlines() if ln.strip()]
    if tty:
        assert len(lines) == 2, lines
        assert lines[0] == "compiling __main__.<lambda> (numba, once: then cached on disk) ..."
        assert lines[1].startswith("compiled __main__.<lambda> in ") and lines[1].endswith(" s")
    else:
        assert lines == []


def test_a_failing_notice_does_not_break_the_compile(tmp_path):
    script = ("import numba\n"
              "from spherevs import jitcache\n"
              "def bad(name, s):\n"
              "    raise OSError('stderr closed')\n"
              "jitcache.notify_compiles(bad)\n"
              "print(numba.njit(lambda x: x + 1.0)(1.0))\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    p = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "2.0", p.stderr
