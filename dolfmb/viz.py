"""Pictures of a results NPZ: tip-deflection/energy plots and chain renderings.

Both functions read the results file written by :func:`dolfmb.simulate.simulate`
(layout in README.md, "Results NPZ") and write a PNG. Neither needs a display:
matplotlib is used through its Agg canvas (no pyplot state), and pyvista/VTK
render off screen through EGL.

matplotlib and pyvista are the ``viz`` extra; they are imported inside the
functions, so importing this module costs nothing.
"""

from __future__ import annotations

import os
import pathlib
import stat
import warnings
from collections.abc import Sequence

import numpy as np

__all__ = ["plot_tips", "render_chain", "load_results", "results_status", "elastic_offsets"]

PathLike = str | os.PathLike[str]

#: keys each function needs from the results NPZ
_TIPS_KEYS = ("t", "body_names", "tip_u", "kinetic", "strain", "work")
_CHAIN_KEYS = ("t", "body_names", "centreline", "centreline_body")

# Categorical colours (matplotlib's tab10), shared by the plot and the render
# so that a body has the same colour in both pictures.
_BODY_COLOURS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)


def _body_colour(index: int) -> str:
    return _BODY_COLOURS[index % len(_BODY_COLOURS)]


#: the ``format`` entry of a results file (the same as ``dolfmb.results.RESULTS_FORMAT``; that
#: module needs DOLFINx, this one must not)
RESULTS_FORMAT = "dolfmb-results"


def results_status(npz_path: PathLike) -> dict[str, object] | None:
    """The metadata of a results file written by dolfmb, without reading its arrays.

    Returns ``{"complete": bool, "scene_sha256": str}``, or None if ``npz_path`` is not a
    regular NPZ file whose ``format`` entry is :data:`RESULTS_FORMAT` (or cannot be read).
    """
    path = pathlib.Path(npz_path)
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):  # never open a FIFO or a device
            return None
        with np.load(path, allow_pickle=False) as data:
            if str(data["format"][()]) != RESULTS_FORMAT:
                return None
            return {"complete": bool(data["complete"][()]), "scene_sha256": str(data["scene_sha256"][()])}
    except Exception:  # not an NPZ (np.load returns an array or raises), no such entries, unreadable
        return None


def _incomplete(path: pathlib.Path, data) -> str | None:
    """The warning for a file whose ``complete`` entry is False (None otherwise)."""
    if "format" not in data.files or "complete" not in data.files or bool(data["complete"][()]):
        return None
    held = (f"its results end at t = {float(data['t'][-1]):.6g} s" if "t" in data.files and data["t"].size
            else "it holds no results yet")
    return (f"{path}: incomplete results (complete = False): the run that wrote it is still running, was "
            f"killed or stopped on an error; {held}")


def load_results(npz_path: PathLike, keys: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Read a results NPZ into a dict, checking that ``keys`` are present.

    ``body_names`` must be stored as a NumPy unicode array (not ``object``):
    the file is opened with ``allow_pickle=False``. A file whose ``complete``
    entry is False (a run in progress, killed or failed) is read with a
    ``UserWarning``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a required key is missing.
    """
    path = pathlib.Path(npz_path)
    with np.load(path, allow_pickle=False) as data:
        incomplete = _incomplete(path, data)
        if incomplete is not None:
            warnings.warn(incomplete, UserWarning, stacklevel=2)
        missing = [k for k in keys if k not in data.files]
        if missing:
            raise ValueError(
                f"{path}: not a dolfmb results file, missing key(s): {', '.join(missing)}"
                if incomplete is None else f"{path}: incomplete results file without key(s): {', '.join(missing)}"
            )
        return {k: data[k] for k in data.files}


def _prepare_output(png_path: PathLike) -> pathlib.Path:
    out = pathlib.Path(png_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


# --------------------------------------------------------------------------
# plot_tips
# --------------------------------------------------------------------------

def plot_tips(npz_path: PathLike, png_path: PathLike) -> pathlib.Path:
    """Plot tip elastic deflections and energies against time.

    Top panel: for every flexible body, the elastic tip deflections u_y (solid)
    and u_z (dashed) in its body axes, in mm. Bodies whose tip deflection is
    identically zero (rigid bodies) are left out, unless all are. Bottom panel:
    kinetic energy T, strain energy U, the potential P (gravity, hinge springs)
    and dissipated energy D when present, and the balance T + U + P - W + D
    (W: work done on the system), in J; it is constant up to the time error.

    Returns:
        The path of the written PNG.
    """
    from matplotlib.figure import Figure  # no pyplot: no backend, no global state

    r = load_results(npz_path, _TIPS_KEYS)
    t = np.asarray(r["t"], dtype=float)
    names = [str(n) for n in np.atleast_1d(r["body_names"])]
    tip_u = np.asarray(r["tip_u"], dtype=float)
    if tip_u.ndim != 3 or tip_u.shape[0] != t.size or tip_u.shape[2] != 3:
        raise ValueError(f"tip_u has shape {tip_u.shape}, expected ({t.size}, N, 3)")

    flexible = [b for b in range(tip_u.shape[1]) if np.any(tip_u[:, b, 1:] != 0.0)]
    shown = flexible or list(range(tip_u.shape[1]))

    fig = Figure(figsize=(9.0, 7.0), dpi=120, layout="constrained")
    ax_u, ax_e = fig.subplots(2, 1, sharex=True)

    for b in shown:
        name = names[b] if b < len(names) else f"body {b}"
        colour = _body_colour(b)
        ax_u.plot(t, 1e3 * tip_u[:, b, 1], color=colour, ls="-", label=f"{name}: $u_y$")
        ax_u.plot(t, 1e3 * tip_u[:, b, 2], color=colour, ls="--", label=f"{name}: $u_z$")
    ax_u.axhline(0.0, color="0.6", lw=0.8, zorder=0)
    ax_u.set_ylabel("tip elastic deflection [mm]")
    ax_u.set_title("Tip deflections (body axes)")
    ax_u.legend(loc="best", fontsize="small", ncols=2 if len(shown) > 2 else 1)
    ax_u.grid(True, alpha=0.3)

    kinetic = np.asarray(r["kinetic"], dtype=float)
    strain = np.asarray(r["strain"], dtype=float)
    work = np.asarray(r["work"], dtype=float)
    # gravity / hinge springs and damping (files without them: zero)
    potential = np.asarray(r.get("potential", np.zeros_like(t)), dtype=float)
    dissipated = np.asarray(r.get("dissipated", np.zeros_like(t)), dtype=float)
    ax_e.plot(t, kinetic, label="kinetic $T$")
    ax_e.plot(t, strain, label="strain $U$")
    balance = "$T + U - W$"
    if np.any(potential != 0.0):
        ax_e.plot(t, potential, label="potential $P$")
        balance = "$T + U + P - W$"
    if np.any(dissipated != 0.0):
        ax_e.plot(t, dissipated, label="dissipated $D$")
        balance = balance[:-1] + " + D$"
    ax_e.plot(t, kinetic + strain + potential - work + dissipated, color="k", lw=1.5, label=balance)
    ax_e.set_xlabel("time $t$ [s]")
    ax_e.set_ylabel("energy [J]")
    ax_e.set_title("Energies")
    ax_e.legend(loc="best", fontsize="small")
    ax_e.grid(True, alpha=0.3)

    out = _prepare_output(png_path)
    fig.savefig(out, format="png")
    return out


# --------------------------------------------------------------------------
# render_chain
# --------------------------------------------------------------------------

def _body_slices(centreline_body: np.ndarray) -> list[np.ndarray]:
    """Point indices of each body, in file order (hinge first)."""
    body = np.asarray(centreline_body, dtype=int)
    n_bodies = int(body.max()) + 1 if body.size else 0
    return [np.flatnonzero(body == b) for b in range(n_bodies)]


def _hinge_tangent(points: np.ndarray) -> np.ndarray:
    """Unit tangent at the first point: one-sided, second order from 3 points."""
    if len(points) >= 3:
        h1 = np.linalg.norm(points[1] - points[0])
        h2 = np.linalg.norm(points[2] - points[1])
        if h1 > 0.0 and h2 > 0.0:
            d = (
                -(2 * h1 + h2) / (h1 * (h1 + h2)) * points[0]
                + (h1 + h2) / (h1 * h2) * points[1]
                - h1 / (h2 * (h1 + h2)) * points[2]
            )
        else:
            d = points[1] - points[0]
    else:
        d = points[1] - points[0]
    n = np.linalg.norm(d)
    return d / n if n > 0.0 else np.array([1.0, 0.0, 0.0])


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``a`` onto unit vector ``b``."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-12:  # opposite: half turn about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


def _hinge_fit(ref: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """The t = 0 shape ``ref`` moved rigidly onto ``cur`` at the hinge.

    The hinge (first point) is matched and the hinge tangent of ``ref`` is
    turned onto that of ``cur`` (a root-clamped body frame, the usual floating
    frame of a flexible link), so a rigid body (2 points) fits exactly.
    """
    if len(ref) < 2:
        return cur[0] + (ref - ref[0])
    rot = _rotation_between(_hinge_tangent(ref), _hinge_tangent(cur))
    return cur[0] + (ref - ref[0]) @ rot.T


def elastic_offsets(centreline: np.ndarray, centreline_body: np.ndarray, step: int) -> np.ndarray:
    """Per-point elastic offset (n_pts, 3) at ``step``, relative to t = 0.

    For each body, the offset of every centreline point from the body's t = 0
    shape moved rigidly with its hinge: hinge point matched, hinge tangent
    turned onto the current one. That is the elastic deflection in a frame
    clamped at the hinge (zero for rigid bodies and rigid motions of straight
    bodies); a visual measure, not read from the solver's body-frame fields.
    """
    x0 = np.asarray(centreline[0], dtype=float)
    x = np.asarray(centreline[step], dtype=float)
    offsets = np.zeros_like(x)
    for idx in _body_slices(centreline_body):
        if idx.size:
            offsets[idx] = x[idx] - _hinge_fit(x0[idx], x[idx])
    return offsets


def _exaggerate(x: np.ndarray, offsets: np.ndarray, slices: list[np.ndarray], scale: float) -> np.ndarray:
    """Scale each body's elastic offsets by ``scale`` and keep the chain joined.

    Body j is translated by the display shift of the point of an earlier body
    nearest to its hinge, so the exaggerated bodies stay connected (a picture,
    not a configuration).
    """
    if scale == 1.0:
        return x.copy()
    shown = x.copy()
    for j, idx in enumerate(slices):
        if not idx.size:
            continue
        shift = np.zeros(3)
        earlier = np.concatenate([np.empty(0, dtype=int), *slices[:j]])
        if earlier.size:
            k = earlier[np.argmin(np.linalg.norm(x[earlier] - x[idx[0]], axis=1))]
            shift = shown[k] - x[k]
        shown[idx] = x[idx] + (scale - 1.0) * offsets[idx] + shift
    return shown


def _polyline(points: np.ndarray):
    import pyvista as pv

    # one polyline cell and no vertex cells (those would show as dots)
    cells = np.concatenate([[len(points)], np.arange(len(points))])
    return pv.PolyData(np.ascontiguousarray(points, dtype=float), lines=cells)


def _view_directions(all_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera direction (normal of the plane the chain moves in) and view-up."""
    centred = all_points - all_points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[-1] if vt.shape[0] == 3 else np.array([0.0, 0.0, 1.0])
    up = np.array([0.0, 0.0, 1.0])
    if abs(normal @ up) > 0.9:  # looking (almost) along z: y up
        up = np.array([0.0, 1.0, 0.0])
    # camera on the side from which +x (else +y) points to the right
    right = np.cross(-normal, up)
    axis = 0 if abs(right[0]) > 1e-6 else 1
    if right[axis] < 0.0:
        normal = -normal
    return normal, up


def _set_offscreen_env() -> None:
    # VTK picks its window class when the render window is created: EGL needs
    # no X server. Respect a choice the user already made.
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def _extent(all_points: np.ndarray) -> tuple[float, tuple[float, ...]]:
    """Tube radius (1 % of the span of ``all_points``) and camera bounds with a margin for the tubes."""
    lo, hi = all_points.min(axis=0), all_points.max(axis=0)
    span = float(np.linalg.norm(hi - lo)) or 1.0
    radius = 0.01 * span
    # a little margin so that tubes and the ground marker are not cut off
    pad = 3.0 * radius
    return radius, (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad, lo[2] - pad, hi[2] + pad)


def _plotter(window_size: tuple[int, int]):
    """An off-screen pyvista plotter with a white background."""
    _set_offscreen_env()
    import pyvista as pv

    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=[int(window_size[0]), int(window_size[1])])
    plotter.set_background("white")
    return plotter


def _draw_chain(plotter, shown: np.ndarray, slices: list[np.ndarray], names: list[str], radius: float,
                base: np.ndarray, reference: np.ndarray | None = None, scalars: np.ndarray | None = None,
                bar: dict | None = None) -> None:
    """Add the chain to ``plotter``: each body's points ``shown`` (n_pts, 3) as a tube, coloured by body
    (with a legend) or by ``scalars`` (n_pts) with ``bar`` = {"title", "cmap", "clim"[, "n_labels"]}, a dark sphere at
    each body's hinge, a dark cube at the ground hinge ``base`` and ``reference`` (n_pts, 3) as thin
    grey lines."""
    import pyvista as pv

    if reference is not None:
        for idx in slices:
            if idx.size >= 2:
                plotter.add_mesh(_polyline(reference[idx]), color="#9a9a9a", line_width=2)
    legend = []
    bar_shown = False
    for b, idx in enumerate(slices):
        if idx.size < 2:
            continue
        tube = _polyline(shown[idx])
        if scalars is not None:
            tube.point_data[bar["title"]] = scalars[idx]
            plotter.add_mesh(
                tube.tube(radius=radius, n_sides=24),
                scalars=bar["title"],
                cmap=bar["cmap"],
                clim=bar["clim"],
                smooth_shading=True,
                show_scalar_bar=not bar_shown,
                scalar_bar_args={
                    "title": bar["title"],
                    "color": "black",
                    "vertical": False,
                    "position_x": 0.3,
                    "position_y": 0.04,
                    "width": 0.4,
                    "height": 0.07,
                    "fmt": "%.3g",
                    "n_labels": bar.get("n_labels", 5),
                },
            )
            bar_shown = True
        else:
            colour = _body_colour(b)
            plotter.add_mesh(tube.tube(radius=radius, n_sides=24), color=colour, smooth_shading=True)
            legend.append([names[b] if b < len(names) else f"body {b}", colour])
        # hinge of the body
        plotter.add_mesh(pv.Sphere(radius=1.4 * radius, center=shown[idx[0]]), color="#404040")

    # ground marker at the base hinge
    plotter.add_mesh(pv.Cube(center=base, x_length=5 * radius, y_length=5 * radius, z_length=5 * radius),
                     color="#303030")

    if legend:
        longest = max(len(name) for name, _ in legend)
        size = (min(0.5, 0.02 + 0.014 * longest), min(0.5, 0.045 * len(legend)))
        box = plotter.add_legend(legend, bcolor="#f2f2f2", border=True, face="rectangle", size=size)
        # inset from the corner (pyvista puts it flush with the window edge)
        box.SetPosition(1.0 - size[0] - 0.02, 1.0 - size[1] - 0.08)
        box.SetPosition2(*size)


def render_chain(
    npz_path: PathLike,
    png_path: PathLike,
    step: int = -1,
    scale: float = 1.0,
    window_size: tuple[int, int] = (1200, 800),
    color_by: str = "body",
    title: str | None = None,
) -> pathlib.Path:
    """Render the deformed chain at time index ``step`` off screen to a PNG.

    Each body's centreline is drawn as a tube (radius 1 % of the chain's span)
    coloured by body (``color_by="body"``, with a legend) or by the elastic
    deflection magnitude in mm (``color_by="deflection"``, see
    :func:`elastic_offsets`). The chain at t = 0 is drawn as a thin grey line,
    the base hinge as a small dark cube, and the title gives the time.
    ``scale`` exaggerates the elastic deflections (1: true geometry);
    ``title`` replaces the default title (the time).

    Returns:
        The path of the written PNG, of exactly ``window_size`` pixels.
    """
    if color_by not in ("body", "deflection"):
        raise ValueError(f"color_by must be 'body' or 'deflection', not {color_by!r}")
    r = load_results(npz_path, _CHAIN_KEYS)
    t = np.asarray(r["t"], dtype=float)
    centreline = np.asarray(r["centreline"], dtype=float)
    if centreline.ndim != 3 or centreline.shape[0] != t.size or centreline.shape[2] != 3:
        raise ValueError(f"centreline has shape {centreline.shape}, expected ({t.size}, n_pts, 3)")
    n_t = t.size
    if not -n_t <= step < n_t:
        raise IndexError(f"step {step} out of range for {n_t} time steps")
    step = step % n_t
    names = [str(n) for n in np.atleast_1d(r["body_names"])]
    slices = _body_slices(r["centreline_body"])

    x = centreline[step]
    offsets = elastic_offsets(centreline, r["centreline_body"], step)
    shown = _exaggerate(x, offsets, slices, float(scale))

    all_points = np.concatenate([centreline.reshape(-1, 3), shown])
    radius, bounds = _extent(all_points)
    deflection_mm = 1e3 * np.linalg.norm(offsets, axis=1)
    bar = ({"title": "elastic deflection [mm]", "cmap": "viridis", "clim": [0.0, float(deflection_mm.max()) or 1.0]}
           if color_by == "deflection" else None)
    base = centreline[0][slices[0][0]] if slices and slices[0].size else all_points.min(axis=0)

    plotter = _plotter(window_size)
    try:
        # reference: the chain at t = 0, thin grey
        _draw_chain(plotter, shown, slices, names, radius, base, reference=centreline[0],
                    scalars=deflection_mm if bar is not None else None, bar=bar)
        plotter.add_axes(color="black")
        title = f"t = {t[step]:.4g} s" if title is None else title
        if scale != 1.0:
            title += f"   (deflection x{scale:g})"
        plotter.add_text(title, position="upper_edge", font_size=14, color="black")

        normal, up = _view_directions(all_points)
        plotter.view_vector(normal, viewup=up)
        plotter.reset_camera(bounds=bounds)
        out = _prepare_output(png_path)
        plotter.screenshot(str(out))
    finally:
        plotter.close()
    return out
