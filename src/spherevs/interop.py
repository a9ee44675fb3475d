"""Poses and twists from the libraries users already have (numpy only: nothing here imports them).

Poses
-----
:func:`as_pose` turns any of these into a float array ``(4, 4)`` or ``(N, 4, 4)``:

- a numpy array (or nested list) ``(4, 4)`` / ``(..., 4, 4)``;
- spatialmath-python ``SE3`` (one pose or many): its ``.A`` is a ``(4, 4)`` array or a list of them;
- scipy's ``RigidTransform`` (scipy >= 1.16, one or many): ``.as_matrix()``;
- ViSP's ``HomogeneousMatrix`` (``visp.core``): ``.numpy()``, or, failing that, ``M[i, j]`` indexing;
- pytransform3d's transforms, which are plain numpy arrays already;
- a list or tuple of any of the above (stacked to ``(N, 4, 4)``).

Objects are recognised by what they have (duck typing), so none of these libraries is imported.

Twists
------
spherevs (like ViSP's ``vpExponentialMap`` and spatialmath's ``Twist3`` / ``SE3.Exp``) orders a
twist ``(v, w)``: linear velocity first (m/s), then angular velocity (rad/s), in the frame being
moved, and moves a pose by ``M exp_SE3(dt (v, w))`` (derivations §1). scipy
(``RigidTransform.from_exp_coords`` / ``as_exp_coords``) and pytransform3d
(``transform_from_exponential_coordinates``, "S theta") use *exponential coordinates* ordered
rotation first: ``(w dt, v dt)`` (rad, m). Both describe the same matrix exponential of the same element of se(3):

``exp_se3((v, w), dt) == RigidTransform.from_exp_coords(twist_to_exp_coords((v, w), dt)).as_matrix()``

so converting is a reordering (and a scaling by ``dt``), done by :func:`twist_to_exp_coords` and
:func:`exp_coords_to_twist`. No other convention change is involved: the translation part of the
exponential coordinates is ``v dt`` (not the pose's translation ``V(w dt) v dt``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["as_pose", "twist_to_exp_coords", "exp_coords_to_twist"]

_TOL = 1e-6


def _matrix_of(x):
    """A float array ``(..., 4, 4)`` from one object of a known kind (no validation)."""
    if isinstance(x, np.ndarray):
        return x
    A = getattr(x, "A", None)                       # spatialmath SE3 (one: array; many: list)
    if A is not None and not callable(A):
        return np.asarray(A if isinstance(A, np.ndarray) else np.stack([np.asarray(a, float) for a in A]),
                          float)
    as_matrix = getattr(x, "as_matrix", None)       # scipy RigidTransform
    if callable(as_matrix):
        return np.asarray(as_matrix(), float)
    to_numpy = getattr(x, "numpy", None)            # ViSP HomogeneousMatrix (visp.core)
    if callable(to_numpy):
        return np.array(to_numpy(), float)
    if isinstance(x, (list, tuple)):
        if len(x) and not isinstance(x[0], (int, float, list, tuple, np.ndarray, np.number)):
            return np.stack([_matrix_of(e) for e in x])   # a list of poses of any kind
        return np.asarray(x, float)
    if hasattr(x, "__getitem__"):                   # last resort: M[i, j] (older ViSP bindings)
        try:
            return np.array([[float(x[i, j]) for j in range(4)] for i in range(4)])
        except (TypeError, IndexError, KeyError, ValueError):
            pass
    return np.asarray(x, float)


def as_pose(x, name="pose", check=True, tol=_TOL):
    """Homogeneous pose(s) as a float array, from numpy, spatialmath, scipy or ViSP.

    Parameters
    ----------
    x : array_like (..., 4, 4), spatialmath SE3, scipy RigidTransform, ViSP HomogeneousMatrix,
        or a list of these
        The pose(s) (metres).
    name : str
        What to call ``x`` in an error message (e.g. ``"start.cMo"``).
    check : bool
        Also check that each pose is rigid: finite, ``R^T R = I`` and ``det R > 0`` to ``tol``, last
        row ``(0, 0, 0, 1)``.
    tol : float

    Returns
    -------
    ndarray, shape (4, 4) or (..., 4, 4), float64
        A new array unless ``x`` already was a float64 numpy array.

    Raises
    ------
    ValueError
        One line naming ``name``: not convertible, wrong shape, not finite or not rigid.
    """
    try:
        M = np.asarray(_matrix_of(x), dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: not a numeric 4x4 matrix (nor a spatialmath SE3, scipy RigidTransform "
                         f"or ViSP HomogeneousMatrix), got {type(x).__name__}") from None
    if M.ndim < 2 or M.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 matrix or a stack (N, 4, 4), got shape {M.shape}")
    if check:
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name}: contains non-finite values")
        R = M[..., :3, :3]
        with np.errstate(over="ignore", invalid="ignore"):     # huge entries: inf error, refused below
            err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
            det = np.linalg.det(R)
        bad = (err > tol) | (det < 0)
        if np.any(bad):
            where = "" if M.ndim == 2 else f" (pose {np.argwhere(bad)[0].tolist()})"
            raise ValueError(f"{name}: rotation part is not a rotation (R^T R != I or det < 0){where}")
        last = np.abs(M[..., 3, :] - (0.0, 0.0, 0.0, 1.0)).max(axis=-1)
        if np.any(last > tol):
            i = np.argwhere(last > tol)[0]
            row = M[(*i, 3)] if M.ndim > 2 else M[3]
            raise ValueError(f"{name}: last row must be [0, 0, 0, 1], got {row.tolist()}")
    return M


def twist_to_exp_coords(twist, dt=1.0):
    """spherevs / ViSP / spatialmath twist ``(v, w)`` held ``dt`` s -> rotation-first exponential
    coordinates ``(w dt, v dt)`` of scipy's ``RigidTransform`` and pytransform3d.

    Parameters
    ----------
    twist : array_like, shape (..., 6)
        ``(v_x, v_y, v_z, w_x, w_y, w_z)``, m/s and rad/s.
    dt : float or array_like, shape (...)
        Duration, s.

    Returns
    -------
    ndarray, shape (..., 6)
        ``(w dt, v dt)``, rad and m.
    """
    t = np.asarray(twist, float)
    if t.shape[-1:] != (6,):
        raise ValueError(f"twist: expected shape (..., 6), got {t.shape}")
    t = t * np.asarray(dt, float)[..., None]
    return np.concatenate([t[..., 3:], t[..., :3]], -1)


def exp_coords_to_twist(exp_coords, dt=1.0):
    """Inverse of :func:`twist_to_exp_coords`: ``(w dt, v dt)`` -> twist ``(v, w)`` over ``dt`` s.

    Parameters
    ----------
    exp_coords : array_like, shape (..., 6)
        Rotation-first exponential coordinates (scipy ``RigidTransform.as_exp_coords()``,
        pytransform3d ``exponential_coordinates_from_transform``), rad and m.
    dt : float or array_like, shape (...)
        Duration, s (> 0).

    Returns
    -------
    ndarray, shape (..., 6)
        ``(v, w)``, m/s and rad/s.
    """
    x = np.asarray(exp_coords, float)
    if x.shape[-1:] != (6,):
        raise ValueError(f"exp_coords: expected shape (..., 6), got {x.shape}")
    x = x / np.asarray(dt, float)[..., None]
    return np.concatenate([x[..., 3:], x[..., :3]], -1)
