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


def _draw_ellipse(img, moments, colour, thickness=1):
    """Draw the ellipse of pixel moments ``(gu, gv, n20, n11, n02)`` (semi-axes 2 sqrt(eig N))."""
    import cv2
    gu, gv, n20, n11, n02 = (float(x) for x in moments)
    lam, vec = np.linalg.eigh(np.array([[n20, n11], [n11, n02]]))
    if not np.all(np.isfinite(lam)) or lam.min() <= 0:
        return
    ang = float(np.degrees(np.arctan2(vec[1, 1], vec[0, 1])))
    axes = (int(round(2 * np.sqrt(lam[1]) * 16)), int(round(2 * np.sqrt(lam[0]) * 16)))
    cv2.ellipse(img, (int(round(gu * 16)), int(round(gv * 16))), axes, ang, 0, 360, colour, thickness,
                cv2.LINE_AA, 4)


def save_video(result, scenario, path, max_frames=150, fps=12):
    """Camera view of a run with overlays (measured ellipse green, desired ellipse red, marks, error),
    rendered with ``spherevs.imaging``; a ``.gif`` (pillow) or, where imageio-ffmpeg is installed,
    an ``.mp4``."""
    import pathlib
    import cv2
    from .imaging import measure, render
    from .scenario import feature_set_of
    path = pathlib.Path(path)
    ro, mo = scenario.image_options()
    fs = feature_set_of(scenario)
    m = len(scenario.target.mark_names) if fs.needs_marks else 0
    mo = type(mo)(**{**mo.__dict__, "marks": m})
    hat = scenario.camera_hat
    goal = measure(render(scenario.camera, scenario.goal_cMo, scenario.target, ro), hat, None, mo)
    rows = np.unique(np.linspace(0, len(result.k) - 1, min(max_frames, len(result.k))).astype(int))
    frames = []
    for r in rows:
        img = render(scenario.camera, result.cMo[r], scenario.target, ro, frame=int(result.k[r]))
        rgb = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img.copy()
        meas = measure(img, hat, None, mo)
        if goal.moments is not None:
            _draw_ellipse(rgb, goal.moments, (220, 40, 40))
        if meas.moments is not None:
            _draw_ellipse(rgb, meas.moments, (40, 220, 40))
        for mk in meas.marks:
            cv2.circle(rgb, (int(round(mk.pixel[0] * 16)), int(round(mk.pixel[1] * 16))), 5 * 16,
                       (40, 120, 255), 1, cv2.LINE_AA, 4)
        txt = f"k={int(result.k[r])}  |e|={np.linalg.norm(result.e[r]):.3g}  {meas.status}"
        cv2.putText(rgb, txt, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)
        frames.append(rgb)
    from .fileio import atomic_path
    # written to a temporary name and renamed (a failure leaves the previous file or none)
    with atomic_path(path, suffix=".tmp" + path.suffix.lower()) as tmp:
        if path.suffix.lower() == ".mp4":
            try:
                import imageio.v3 as iio
                iio.imwrite(tmp, np.stack(frames), fps=fps, codec="libx264")
            except Exception as exc:        # imageio-ffmpeg missing or unusable: say so, write nothing
                raise ValueError(f"--video: cannot write mp4 ({str(exc).splitlines()[0] if str(exc) else exc!r}); "
                                 "use a .gif") from None
        else:
            from PIL import Image
            ims = [Image.fromarray(f) for f in frames]
            ims[0].save(tmp, format="GIF", save_all=True, append_images=ims[1:], duration=int(1000 / fps),
                        loop=0)
    return path
