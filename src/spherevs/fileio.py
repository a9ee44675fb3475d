"""Files at the boundary: bounded reads and atomic writes.

Every file spherevs reads from a user goes through :func:`read_bytes` (a regular file, at most a
budget of bytes, checked before reading), and every file it writes goes through
:func:`write_atomic` / :func:`atomic_path` (a temporary name in the same folder, fsync, rename), so
an interrupted or failed write leaves the previous file or none, never a truncated one.
"""
from __future__ import annotations

import contextlib
import os
import pathlib
import re
import stat
import tempfile
import tomllib

__all__ = ["FileError", "MAX_INPUT_BYTES", "read_bytes", "read_text", "write_atomic", "atomic_path",
           "savefig_atomic", "json_safe", "MAX_TOML_DEPTH", "parse_toml", "read_toml",
           "MAX_IMAGE_PIXELS"]

#: Largest text input (scenario, campaign, goal, calibration, URDF file) read, bytes.
MAX_INPUT_BYTES = 8 * 1024 * 1024

#: Pixel budget of one image (an image file, a video frame, a camera imaged by ``--images``):
#: 12 Mpx (e.g. 4000 x 3000). Rendering or measuring costs about 165 bytes per pixel (measured:
#: 2.0 GB at 12 Mpx), so one image stays near 2 GB.
MAX_IMAGE_PIXELS = 12_000_000


_UMASK = os.umask(0o022)                        # read once (os.umask can only be read by setting it)
os.umask(_UMASK)


class FileError(ValueError):
    """A file that cannot be read or written; the message names the file and the cause."""


def read_bytes(path, max_bytes=MAX_INPUT_BYTES, what="file"):
    """The bytes of a regular file of at most ``max_bytes``; :class:`FileError` naming it otherwise
    (missing, a folder, a device or pipe, too large, unreadable)."""
    p = pathlib.Path(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise FileError(f"{p}: cannot read {what} ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise FileError(f"{p}: not a regular file (a {what} must be a file)")
    if st.st_size > max_bytes:
        raise FileError(f"{p}: {what} of {st.st_size} bytes is larger than the limit of {max_bytes} bytes")
    try:
        with open(p, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise FileError(f"{p}: cannot read {what} ({exc.strerror})") from None
    if len(data) > max_bytes:
        raise FileError(f"{p}: {what} is larger than the limit of {max_bytes} bytes")
    return data


def read_text(path, max_bytes=MAX_INPUT_BYTES, what="file"):
    """The UTF-8 text of a regular file (see :func:`read_bytes`); :class:`FileError` if not UTF-8."""
    data = read_bytes(path, max_bytes, what)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FileError(f"{path}: {what} is not UTF-8 text (byte {exc.start})") from None


@contextlib.contextmanager
def atomic_path(path, suffix=None):
    """Context giving a temporary path beside ``path``; on success it is fsynced and renamed to
    ``path``, on any error it is removed and :class:`FileError` names ``path`` (OSError only)."""
    path = pathlib.Path(path)
    if path.exists() and not path.is_file():          # never rename over a folder or a device
        raise FileError(f"{path}: cannot write (exists and is not a regular file)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or (path.suffix + ".tmp"),
                                   dir=path.parent)
        os.fchmod(fd, 0o666 & ~_umask())         # mkstemp makes 0600: give the usual mode of a new file
        os.close(fd)
    except OSError as exc:
        raise FileError(f"{path}: cannot write ({exc.strerror})") from None
    tmp = pathlib.Path(tmp)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)             # mkstemp's 0600 -> what open() would have given
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise FileError(f"{path}: cannot write ({exc.strerror})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path, data):
    """Write ``data`` (str as UTF-8, or bytes) to ``path`` atomically."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def savefig_atomic(fig, path, **kw):
    """``fig.savefig(path)`` atomically (the format is taken from ``path``'s suffix)."""
    path = pathlib.Path(path)
    fmt = kw.pop("format", path.suffix.lstrip(".") or "png")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, **kw)


def json_safe(x):
    """``x`` (dicts, lists, tuples, numbers) with every non-finite float replaced by None, numpy
    scalars and arrays made plain, so that ``json.dumps(..., allow_nan=False)`` accepts it (JSON has
    no NaN or Infinity)."""
    import math
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):      # numpy scalar or array
        x = x.tolist()
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


#: Deepest nesting of arrays / tables accepted in a TOML input (spherevs files need fewer than 6).
MAX_TOML_DEPTH = 64

# a chain of MAX_TOML_DEPTH dotted key parts (``a.b.c...``): tomllib builds such keys in quadratic
# time, so they are refused before parsing (possessive quantifiers: linear scan, < 1 s for 8 MB)
_KEY_CHAIN = re.compile(r"(?<![A-Za-z0-9_\-\"'])(?:(?:[A-Za-z0-9_\-]++|\"[^\"\n]*+\"|'[^'\n]*+')[ \t]*+\.[ \t]*+)"
                        r"{%d}" % MAX_TOML_DEPTH)


def _depth(obj):
    """Nesting depth of parsed TOML (dicts and lists), iteratively."""
    best, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (dict, list)):
            best = max(best, d)
            if best > MAX_TOML_DEPTH:
                return best
            stack.extend((x, d + 1) for x in (o.values() if isinstance(o, dict) else o))
    return best


def parse_toml(text, src, what="file"):
    """Parsed TOML text; :class:`FileError` naming ``src`` when invalid or nested more than
    :data:`MAX_TOML_DEPTH` levels (refused fast: a deep nesting never reaches a RecursionError's
    traceback, a long dotted-key chain is refused before parsing)."""
    deep = f"{src}: {what} is nested too deeply (more than {MAX_TOML_DEPTH} levels of arrays, tables or dotted keys)"
    if _KEY_CHAIN.search(text):
        raise FileError(deep)
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FileError(f"{src}: {what} is not valid TOML ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise FileError(deep) from None
    if _depth(d) > MAX_TOML_DEPTH:
        raise FileError(deep)
    return d


def read_toml(path, max_bytes=MAX_INPUT_BYTES, what="file"):
    """A TOML file as a dict (:func:`read_text`, then :func:`parse_toml`); :class:`FileError` naming it."""
    return parse_toml(read_text(path, max_bytes, what), path, what)
