"""Measurement of a sphere: what the camera gives (pixel moments or a pixel contour), whether the
whole image is usable, and its conversion by the controller, with the controller's (estimated)
intrinsics, into ``s`` and normalised moments.

The analytic route here is exact; ``spherevs.imaging`` (later) measures the same quantities from
pixels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cameras import ContourCamera
from .features import s_from_directions, s_from_moments
from .geometry import norm
from .projection import (contour_on_sphere, ellipse_points, min_msz_on_contour, moments_to_normalised,
                         pixel_moments)

__all__ = ["SphereImage", "LOST_REASONS", "MARK_REASONS", "image_sphere", "visibility",
           "mark_visibility", "image_marks", "controller_measurement", "ROUTES"]

#: reason codes for a sphere that cannot be measured; index 0 means "visible" (codes 6-9 are those of
#: a measurement from pixels, ``spherevs.imaging.measure``)
LOST_REASONS = ("", "camera_inside_sphere", "behind_camera", "outside_image", "dead_zone",
                "outside_field", "no_ball", "ball_clipped", "mark_missing", "ambiguous")
#: reason codes for a mark: 0 visible, 1 hidden by the sphere, 2 outside the image (or the lens's field)
MARK_REASONS = ("", "hidden", "outside_image")
ROUTES = ("moments", "contour")


@dataclass
class SphereImage:
    """What the camera measures of a sphere, for a batch of poses.

    Attributes
    ----------
    moments : ndarray (..., 5) or None
        Pixel moments ``(gu, gv, n20p, n11p, n02p)`` (unified cameras).
    contour : ndarray (..., n, 2) or None
        Pixel points of the image contour (fisheye, or the contour route).
    lost : ndarray (...) of int
        0 when the whole contour is usable, otherwise an index into :data:`LOST_REASONS`.
    """

    moments: np.ndarray | None
    contour: np.ndarray | None
    lost: np.ndarray
    marks: np.ndarray | None = None        # (..., m, 2) pixel points of the marks
    marks_lost: np.ndarray | None = None   # (..., m) index into MARK_REASONS

    @property
    def centre(self):
        """Pixel centre of the image region ``(..., 2)`` (centre of the contour points for fisheye)."""
        if self.moments is not None:
            return self.moments[..., :2]
        return self.contour.mean(axis=-2)


def visibility(camera, O, R, mp=None, n=128):
    """Reason code (see :data:`LOST_REASONS`) for each sphere: 0 when its whole image contour lies in
    ``[0, width] x [0, height]``, outside the dead zone and (unified) has ``msz + xi > 0``.

    Parameters
    ----------
    camera : UnifiedCamera or ContourCamera
    O : ndarray (..., 3)
        Sphere centres, camera frame, m.
    R : float
    mp : ndarray (..., 5), optional
        Pixel moments, if already computed (unified cameras).
    """
    O = np.asarray(O, float)
    dist = norm(O)
    code = np.zeros(O.shape[:-1], dtype=np.int8)
    inside = dist <= R
    safe_O = np.where(inside[..., None], [0.0, 0.0, 1.0 + 2 * R], O)
    if isinstance(camera, ContourCamera):                    # fisheye, double sphere, EUCM
        ms = contour_on_sphere(safe_O, R, n)
        bad_field = ~np.all(camera.visible_directions(ms), axis=-1)
        bad_img = ~np.all(camera.in_image(camera.project(ms)), axis=-1)
        code = np.where(bad_img, 3, code)
        code = np.where(bad_field, 5, code)
    else:
        behind = min_msz_on_contour(safe_O, R) + camera.xi <= 0
        with np.errstate(all="ignore"):
            if mp is None:
                mp = pixel_moments(safe_O, R, camera)
            hu, hv = 2 * np.sqrt(mp[..., 2]), 2 * np.sqrt(mp[..., 4])     # bounding box of the ellipse
            out = ~((mp[..., 0] - hu >= 0) & (mp[..., 0] + hu <= camera.width)
                    & (mp[..., 1] - hv >= 0) & (mp[..., 1] + hv <= camera.height))
            if camera.dead_zone_radius > 0:
                pts = ellipse_points(mp, n)
                near = np.min(np.hypot(pts[..., 0] - camera.u0, pts[..., 1] - camera.v0), -1)
                du, dv = camera.u0 - mp[..., 0], camera.v0 - mp[..., 1]
                n20, n11, n02 = mp[..., 2], mp[..., 3], mp[..., 4]
                det = n20 * n02 - n11 * n11
                q = (n02 * du * du - 2 * n11 * du * dv + n20 * dv * dv) / (4 * det)  # < 1: centre inside
                code = np.where((near <= camera.dead_zone_radius) | (q < 1), 4, code)
        code = np.where(out, 3, code)
        code = np.where(behind, 2, code)
    return np.where(inside, 1, code).astype(np.int8)


def mark_visibility(camera, O, R, P, on_surface):
    """Reason codes (:data:`MARK_REASONS`) of marks ``P`` ``(..., m, 3)`` (camera frame) of a sphere
    centred at ``O`` ``(..., 3)``.

    A mark on the surface is visible when it faces the camera (``P^T (P - O) < 0``: it lies on the
    visible dome hat); a mark off the surface when the segment from the camera to it does not cross
    the sphere. Both must project inside the image.
    """
    P = np.asarray(P, float)
    O = np.asarray(O, float)[..., None, :]
    PO = np.einsum("...i,...i->...", P, O)
    PP = np.einsum("...i,...i->...", P, P)
    facing = np.einsum("...i,...i->...", P, P - O) < 0
    disc = PO * PO - PP * (np.einsum("...i,...i->...", O, O) - R * R)
    with np.errstate(invalid="ignore"):
        t1 = (PO - np.sqrt(np.maximum(disc, 0))) / PP
    clear = (disc <= 0) | (t1 >= 1) | (t1 <= 0)
    hidden = np.where(np.asarray(on_surface), ~facing, ~clear)
    code = np.where(camera.sees(P), 0, 2)
    return np.where(hidden, 1, code).astype(np.int8)


def image_marks(camera, cMo, R, marks, on_surface):
    """Pixels ``(..., m, 2)`` and reason codes ``(..., m)`` of target marks ``(m, 3)`` (target frame)
    seen from poses ``cMo`` ``(..., 4, 4)`` of a sphere of radius ``R``."""
    P = np.einsum("...ij,mj->...mi", cMo[..., :3, :3], marks) + cMo[..., None, :3, 3]
    with np.errstate(all="ignore"):
        return camera.project(P), mark_visibility(camera, cMo[..., :3, 3], R, P, on_surface)


def image_sphere(camera, O, R, route="moments", n_contour=64):
    """The camera's measurement of spheres of radius ``R`` centred at ``O`` ``(..., 3)`` (camera frame).

    Unified cameras give pixel moments (and, with ``route="contour"``, contour points); the fisheye
    always gives contour points. Values of lost spheres are not meaningful.
    """
    O = np.asarray(O, float)
    with np.errstate(all="ignore"):
        mp = None if isinstance(camera, ContourCamera) else pixel_moments(O, R, camera)
        lost = visibility(camera, O, R, mp)
        contour = None
        if mp is None or route == "contour":
            contour = camera.project(contour_on_sphere(O, R, n_contour))
    return SphereImage(mp, contour, lost)


def _flat(p):
    """Per-run intrinsics are stored ``(N, 1)`` (to broadcast over points); moments want ``(N,)``."""
    return p[..., 0] if np.ndim(p) == 2 else p


def controller_measurement(image, camera_hat, route="moments", h2="paper"):
    """``s`` (and normalised moments) as the controller computes them with its intrinsics ``camera_hat``.

    Moments route (unified cameras): eq (20) with the estimated intrinsics, then eqs (13)-(16) with
    the estimated xi. Contour route (fisheye, or on request): lift the contour with the estimated
    model and fit the plane (derivations §12.2).

    Returns
    -------
    s : ndarray (..., 3)
    mn : ndarray (..., 5) or None
    """
    mn = None
    if image.moments is not None and not isinstance(camera_hat, ContourCamera):
        c = camera_hat
        mn = moments_to_normalised(image.moments, _flat(c.ax), _flat(c.ay), _flat(c.u0), _flat(c.v0))  # (20)
        if route == "moments":
            return s_from_moments(mn, _flat(c.xi), h2), mn                    # (13)-(16)
    return s_from_directions(camera_hat.lift(image.contour)), mn               # derivations §12.2
