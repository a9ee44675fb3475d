"""Camera views of the paper's figures (Figs 6, 11, 15, 18-20 (a-b), 16 (b-d)): the start and desired
images rendered with :func:`spherevs.imaging.render` (the true camera), the sphere's contour at both
poses drawn over them, and the image trajectories of the ball centre and of the marks along a run."""
from __future__ import annotations

import numpy as np

from ..fileio import savefig_atomic
from ..measurement import image_marks, image_sphere

__all__ = ["camera_views", "mark_tracks", "image_tracks_figure"]


def mark_tracks(scenario, res):
    """Pixels ``(K, m, 2)`` of the target's marks along a run (true camera), NaN where a mark is hidden
    or outside the image; ``(K, 0, 2)`` for a target without marks."""
    tg = scenario.target
    marks = getattr(tg, "marks", None)
    if marks is None or len(marks) == 0:
        return np.zeros((len(res.k), 0, 2))
    px, code = image_marks(scenario.camera, res.cMo, tg.radius, np.asarray(marks, float), tg.on_surface)
    return np.where((code == 0)[..., None], px, np.nan)


def _contour(scenario, cMo):
    tg = scenario.target
    if not getattr(tg, "analytic_image", True):          # the ellipsoid: no analytic contour
        return None
    img = image_sphere(scenario.camera, np.asarray(cMo, float)[None, :3, 3], tg.radius, "contour", 128)
    return img.contour[0]


def _image(scenario, cMo):
    from ..imaging import render
    ro, _ = scenario.image_options()
    return render(scenario.camera, np.asarray(cMo, float), scenario.target, ro)


def camera_views(out, name, scenario, res=None, title="", labels=("initial image", "desired image")):
    """Figure ``out/name``: the start image (a) and the desired image (b), each with the sphere's
    contour at the start (green) and at the goal (red); with a run ``res``, the image trajectories of
    the ball centre and of the marks are drawn on the start image.

    Returns
    -------
    str
        ``name``.
    """
    import matplotlib.pyplot as plt
    start = scenario.start_cMo if res is None else res.cMo[0]
    poses = (start, scenario.goal_cMo)
    cam = scenario.camera
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.4))
    contours = [_contour(scenario, M) for M in poses]
    for ax, M, lab in zip(axs, poses, labels):
        ax.imshow(_image(scenario, M), cmap="gray", vmin=0, vmax=255)
        for c, col in zip(contours, ("lime", "red")):
            if c is not None:
                ax.plot(np.r_[c[:, 0], c[:1, 0]], np.r_[c[:, 1], c[:1, 1]], color=col, lw=0.8)
        ax.set_title(lab)
        ax.set_xlim(0, cam.width)
        ax.set_ylim(cam.height, 0)
        ax.set_xticks([])
        ax.set_yticks([])
    if res is not None:
        ax = axs[0]
        ax.plot(res.centre[:, 0], res.centre[:, 1], color="yellow", lw=1.0, label="ball centre")
        tracks = mark_tracks(scenario, res)
        for j in range(tracks.shape[1]):
            name_j = scenario.target.mark_names[j] if hasattr(scenario.target, "mark_names") else f"P{j + 1}"
            ax.plot(tracks[:, j, 0], tracks[:, j, 1], lw=0.9, label=f"mark {name_j}")
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    savefig_atomic(fig, out / name, dpi=80)
    plt.close(fig)
    return name


def image_tracks_figure(out, name, scenario, results, labels, title):
    """Fig 16 (b-d): the image trajectories of the ball centre and of each mark (one panel each), for
    several runs of the same start (e.g. scc and sn), in pixels."""
    import matplotlib.pyplot as plt
    tracks = [mark_tracks(scenario, r) for r in results]
    m = tracks[0].shape[1]
    names = list(getattr(scenario.target, "mark_names", [f"P{j + 1}" for j in range(m)]))
    fig, axs = plt.subplots(1, 1 + m, figsize=(4.2 * (1 + m), 3.6))
    panels = [("ball centre (dome hat summit)", [r.centre for r in results])]
    panels += [(f"mark {names[j]}", [t[:, j] for t in tracks]) for j in range(m)]
    for ax, (lab, ps) in zip(np.atleast_1d(axs), panels):
        for p, run_label in zip(ps, labels):
            ax.plot(p[:, 0], p[:, 1], label=run_label)
            c = ax.lines[-1].get_color()
            ax.plot(*p[0], "o", ms=4, c=c)
            ax.plot(*p[-1], "*", ms=7, c=c)
        allp = np.concatenate([q[np.all(np.isfinite(q), axis=1)] for q in ps])
        lo, hi = allp.min(0), allp.max(0)
        mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2 * 1.15, 5.0)
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] + half, mid[1] - half)          # image rows downwards
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_title(lab, fontsize=9)
        ax.set_xlabel("u (px)")
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    savefig_atomic(fig, out / name, dpi=80)
    plt.close(fig)
    return name
