"""Paper-style figures (matplotlib, Agg): feature error, velocities, 3-D camera path, image path."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_error", "plot_velocity", "plot_camera_path", "plot_image_path", "run_figure"]


def _ax(ax, projection=None):
    if ax is None:
        fig = plt.figure(figsize=(5, 3.6))
        ax = fig.add_subplot(111, projection=projection)
    return ax


def plot_error(result, ax=None):
    """Feature error ``e = s - s*`` against the iteration (the paper's panels (a))."""
    ax = _ax(ax)
    for i, lab in enumerate(result.labels):
        ax.plot(result.k, result.e[:, i], label=f"${lab}$ error" if "_" in lab else f"{lab} error")
    ax.set_xlabel("iteration")
    ax.set_ylabel("feature error")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return ax


def plot_velocity(result, ax=None):
    """Camera twist (m/s, rad/s) against the iteration (the paper's panels (b))."""
    ax = _ax(ax)
    for i, lab in enumerate(("$v_x$", "$v_y$", "$v_z$", r"$\omega_x$", r"$\omega_y$", r"$\omega_z$")):
        ax.plot(result.k, result.v[:, i], label=lab, ls="-" if i < 3 else "--")
    ax.set_xlabel("iteration")
    ax.set_ylabel("velocity (m/s, rad/s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return ax


def plot_camera_path(results, labels=None, ax=None):
    """3-D path of the camera centre in the target frame (m); the sphere is at the origin."""
    ax = _ax(ax, "3d")
    labels = labels or [None] * len(results)
    for res, lab in zip(results, labels):
        p = res.camera_path
        ax.plot(p[:, 0], p[:, 1], p[:, 2], label=lab)
        c = ax.lines[-1].get_color()
        ax.scatter(*p[0], marker="o", s=12, color=c)
        ax.scatter(*p[-1], marker="*", s=40, color=c)
    ax.scatter(0, 0, 0, marker="o", s=30, c="gray", alpha=0.6, label="target")
    allp = np.concatenate([r.camera_path for r in results] + [np.zeros((1, 3))])
    mid, half = (allp.max(0) + allp.min(0)) / 2, (allp.max(0) - allp.min(0)).max() / 2 + 1e-3
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(fontsize=7)
    return ax


def plot_image_path(results, camera, labels=None, ax=None):
    """Path of the image centre of the sphere (px), with the image border and dead zone."""
    ax = _ax(ax)
    labels = labels or [None] * len(results)
    for res, lab in zip(results, labels):
        ax.plot(res.centre[:, 0], res.centre[:, 1], label=lab)
        ax.plot(*res.centre[0], "o", ms=4, c=ax.lines[-1].get_color())
        ax.plot(*res.centre[-1], "*", ms=7, c=ax.lines[-1].get_color())
    ax.add_patch(plt.Rectangle((0, 0), camera.width, camera.height, fill=False, lw=0.8))
    rd = getattr(camera, "dead_zone_radius", 0.0)
    if rd:
        ax.add_patch(plt.Circle((camera.u0, camera.v0), rd, color="k", alpha=0.25, label="dead zone"))
    ax.set_xlim(-10, camera.width + 10)
    ax.set_ylim(camera.height + 10, -10)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.grid(alpha=0.3)
    if any(labels):
        ax.legend(fontsize=7)
    return ax


def run_figure(result, camera, title, path):
    """The four panels of one run (error, velocities, camera path, image path) saved to ``path``."""
    fig = plt.figure(figsize=(11, 8))
    plot_error(result, fig.add_subplot(221))
    plot_velocity(result, fig.add_subplot(222))
    plot_camera_path([result], ax=fig.add_subplot(223, projection="3d"))
    plot_image_path([result], camera, ax=fig.add_subplot(224))
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
