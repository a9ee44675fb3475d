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
