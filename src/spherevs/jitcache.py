"""numba's on-disk cache, kept true to every source file a compiled kernel links.

numba keys a cached function on its own source file only: a kernel that calls compiled helpers of
another module (``fast6``'s kernel calls ``fast``'s, ``fastqp``'s calls both) would go on loading the
old machine code after an edit of that other module. :func:`track` stores a digest of all those files
beside the cache and empties the kernel's cache index when the digest changes. The lowest floor of the
package: it imports nothing from spherevs.
"""
import hashlib
import os


def _digest(modules):
    h = hashlib.sha256()
    for m in modules:
        path = getattr(m, "__file__", None)
        if path:
            with open(path, "rb") as f:
                h.update(f.read())
    return h.hexdigest()


def track(dispatcher, *modules):
    """Invalidate ``dispatcher``'s cached machine code when the source of any of ``modules`` changed.

    Parameters
    ----------
    dispatcher : numba dispatcher
        Made with ``cache=True`` and not yet called.
    *modules : module
        The modules whose compiled helpers it links (its own module is tracked by numba).

    Returns
    -------
    dispatcher
        The same dispatcher. Without a cache (numba's internals differ, a read-only folder) nothing is
        done: numba then compiles as usual.
    """
    listen()
    cache = getattr(dispatcher, "_cache", None)
    path = getattr(cache, "_cache_path", None)
    if path is None or not modules:
        return dispatcher
    try:
        stamp = os.path.join(path, "%s.%s.deps" % (dispatcher.py_func.__module__, dispatcher.py_func.__qualname__))
        digest = _digest(modules)
        try:
            with open(stamp) as f:
                if f.read() == digest:
                    return dispatcher
        except OSError:
            pass
        cache.flush()                                  # an empty index: the next call compiles and saves
        os.makedirs(path, exist_ok=True)
        tmp = "%s.%d.tmp" % (stamp, os.getpid())
        with open(tmp, "w") as f:
            f.write(digest)
        os.replace(tmp, stamp)
    except OSError:
        pass
    return dispatcher


# ------------------------------------------------------------------------------------------------
# First-use notices: a kernel that is not in the cache compiles for seconds to a minute, silently. The
# command line asks to be told (:func:`notify_compiles`, on a terminal only); the library prints nothing.
_NOTIFY = {"callback": None, "listener": None}


def notify_compiles(callback):
    """Have ``callback`` told of every compile numba starts and ends outside another one.

    Parameters
    ----------
    callback : callable or None
        ``callback(name, seconds)``: ``name`` is the compiled function's ``module.qualname``;
        ``seconds`` is None when its compile starts and its wall seconds when it ends (the helpers it
        compiles on the way included). Called only on a real compile: a kernel loaded from numba's
        on-disk cache says nothing. None stops the notices.

    Notes
    -----
    Does not import numba: the listener is registered when numba is imported already, else by the first
    kernel made afterwards (:func:`listen`).
    """
    _NOTIFY["callback"] = callback
    import sys
    if callback is not None and "numba" in sys.modules:
        listen()


def compile_callback():
    """The callback :func:`notify_compiles` set (None when none is), for a worker process to set too."""
    return _NOTIFY["callback"]


def listen():
    """Register the compile listener of :func:`notify_compiles` (once; nothing when no callback is set).
    Called where a kernel is made, numba being imported there."""
    if _NOTIFY["callback"] is None or _NOTIFY["listener"] is not None:
        return
    import time
    from numba.core import event

    class _Outermost(event.Listener):
        def __init__(self):
            self.depth, self.t0 = 0, 0.0

        def on_start(self, ev):
            self.depth += 1
            if self.depth == 1:
                self.t0 = time.perf_counter()
                self._tell(ev, None)

        def on_end(self, ev):
            self.depth -= 1
            if self.depth == 0:
                self._tell(ev, time.perf_counter() - self.t0)

        @staticmethod
        def _tell(ev, seconds):
            cb = _NOTIFY["callback"]
            if cb is not None:
                try:
                    f = ev.data["dispatcher"].py_func
                    cb(f"{f.__module__}.{f.__qualname__}", seconds)
                except Exception:                         # noqa: BLE001 (a notice never breaks a compile)
                    pass

    _NOTIFY["listener"] = _Outermost()
    event.register("numba:compile", _NOTIFY["listener"])
