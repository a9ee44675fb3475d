"""Paper-style figures (matplotlib): feature error, velocities, 3-D camera path, image path.

The library never selects a matplotlib backend (only the command line selects Agg): new figures are
plain :class:`matplotlib.figure.Figure` objects, not registered with pyplot, so a notebook shows
each one once (as the value of a cell) and a script saves it with ``fig.savefig``.
"""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

__all__ = ["DisplayFigure", "plot_error", "plot_velocity", "plot_camera_path", "plot_image_path", "run_figure",
           "new_figure", "figure_png", "html_table", "math_label", "check_video_writer"]


class DisplayFigure(Figure):
    """A matplotlib Figure with ``_repr_png_``: a notebook shows it (once) as the value of a cell,
    whether or not pyplot's inline backend was activated."""

    def _repr_png_(self):
        return figure_png(self, dpi=self.dpi)


def new_figure(figsize=(5, 3.6)):
    """A :class:`DisplayFigure` outside pyplot (no backend chosen, nothing to close)."""
    return DisplayFigure(figsize=figsize)


def _ax(ax, projection=None):
    if ax is None:
        ax = new_figure().add_subplot(111, projection=projection)
    return ax


def figure_png(fig, dpi=80):
    """PNG bytes of a figure (for ``_repr_png_``)."""
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def _flat(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", (f"{v:.4g}" if isinstance(v, float) else v)


def html_table(rows, caption=None):
    """A small HTML table (for ``_repr_html_``) of ``(name, value)`` pairs, or of a mapping (nested
    mappings flattened to dotted names, e.g. a campaign summary's ``features.s.success_rate``);
    names and values are escaped."""
    import html
    if isinstance(rows, dict):
        rows = list(_flat(rows))
    cap = f"<caption>{html.escape(str(caption))}</caption>" if caption else ""
    body = "".join(f"<tr><th style='text-align:left'>{html.escape(str(k))}</th>"
                   f"<td style='text-align:left'>{html.escape(str(v))}</td></tr>" for k, v in rows)
    return f"<table>{cap}{body}</table>"


# feature-label heads (features' ``labels``) as mathtext; a head with its own subscript takes the
# component after a comma (``os_x`` -> o_{s,x})
_HEADS = {"thetau": (r"\theta u", ""), "theta": (r"\theta", ""), "rho": (r"\rho", ""),
          "zeta": (r"\zeta", ""), "os": ("o", "s"), "st": ("s", "t")}


def math_label(label):
    """A feature label as mathtext: ``thetau_x`` -> ``$\\theta u_{x}$``, ``os_x`` -> ``$o_{s,x}$``,
    ``rho`` -> ``$\\rho$``, ``n_20`` -> ``$n_{20}$``; a label already in ``$...$`` is kept."""
    lab = str(label)
    if lab.startswith("$"):
        return lab
    head, _, idx = lab.partition("_")
    tex, sub = _HEADS.get(head, (head, ""))
    sub = ",".join(x for x in (sub, idx) if x)
    return f"${tex}_{{{sub}}}$" if sub else f"${tex}$"


def plot_error(result, ax=None):
    """Feature error ``e = s - s*`` against the iteration (the paper's panels (a))."""
    ax = _ax(ax)
    for i, lab in enumerate(result.labels):
        ax.plot(result.k, result.e[:, i], label=f"{math_label(lab)} error")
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
    ax.set_box_aspect((1, 1, 1))        # equal limits in a cube: one metre is as long on x, y and z
    from matplotlib.ticker import MaxNLocator
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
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
    from matplotlib.patches import Circle, Rectangle
    ax.add_patch(Rectangle((0, 0), camera.width, camera.height, fill=False, lw=0.8))
    rd = getattr(camera, "dead_zone_radius", 0.0)
    if rd:
        ax.add_patch(Circle((camera.u0, camera.v0), rd, color="k", alpha=0.25, label="dead zone"))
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
    """The four panels of one run (error, velocities, camera path, image path) saved to ``path``
    (atomically)."""
    from .fileio import savefig_atomic
    fig = new_figure(figsize=(11, 8))
    plot_error(result, fig.add_subplot(221))
    plot_velocity(result, fig.add_subplot(222))
    plot_camera_path([result], ax=fig.add_subplot(223, projection="3d"))
    plot_image_path([result], camera, ax=fig.add_subplot(224))
    fig.suptitle(title)
    fig.tight_layout()
    savefig_atomic(fig, path, dpi=90)
    return path


def check_video_writer(path):
    """Check before a run that :func:`save_video` can write ``path``.

    Raises
    ------
    ValueError
        One line naming ``--video`` and ``path``: the suffix is neither ``.gif`` nor ``.mp4``, or an
        ``.mp4`` is asked for without imageio and imageio-ffmpeg (``pip install 'spherevs[video]'``).
    """
    import importlib.util
    import pathlib
    suffix = pathlib.Path(path).suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"--video: expected a .gif or .mp4 file name, got {path}")
    if suffix == ".mp4":
        missing = [m for m in ("imageio", "imageio_ffmpeg") if importlib.util.find_spec(m) is None]
        if missing:
            raise ValueError(f"--video {path}: writing .mp4 needs {' and '.join(missing).replace('_', '-')} "
                             "(pip install 'spherevs[video]'), or use a .gif")
        try:
            import imageio_ffmpeg
            imageio_ffmpeg.get_ffmpeg_exe()
        except Exception as exc:          # the package is there but has no usable ffmpeg binary
            raise ValueError(f"--video {path}: imageio-ffmpeg has no ffmpeg ({exc}); use a .gif") from None
    return pathlib.Path(path)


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
