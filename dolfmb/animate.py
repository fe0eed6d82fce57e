"""Animations of a results NPZ: the chain moving, as a GIF or an MP4 (pyvista off screen).

:func:`frames` says what each frame shows (its record, time label, drawn
points and colour values); :func:`animate` draws them with the rendering of
:mod:`dolfmb.viz` and writes the movie with imageio (GIF through pillow, MP4
through imageio-ffmpeg; both the ``viz`` extra).

The drawn chain of a frame is ``rigid + scale (centreline - rigid)``:
``rigid`` is the channel ``centreline_rigid``, the chain with every elastic
coordinate zero and the same hinge and base motion, so ``scale`` magnifies the
elastic displacement about the rigid configuration and the magnified chain
stays joined at its hinges. The rigid chain is drawn as a thin grey line.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import warnings

import numpy as np

from . import viz

#: colour fields: name -> (channel, component, unit); "displacement" is |centreline - centreline_rigid|
FIELDS = {
    "displacement": ("centreline - centreline_rigid", None, "m"),
    "u_x": ("centreline_u", 0, "m"), "u_y": ("centreline_u", 1, "m"), "u_z": ("centreline_u", 2, "m"),
    "psi_x": ("centreline_psi", 0, "rad"), "psi_y": ("centreline_psi", 1, "rad"),
    "psi_z": ("centreline_psi", 2, "rad"),
    "N": ("section_forces", 0, "N"), "Q_y": ("section_forces", 1, "N"), "Q_z": ("section_forces", 2, "N"),
    "T": ("section_moments", 0, "N m"), "M_y": ("section_moments", 1, "N m"), "M_z": ("section_moments", 2, "N m"),
}
#: the values of ``color``
COLORS = ("body", *FIELDS)
#: camera presets: name -> (direction from the chain to the camera, view-up); "auto" looks along the
#: normal of the plane the chain moves in (as :func:`dolfmb.viz.render_chain`)
CAMERAS = {"auto": None, "iso": ((1.0, 1.0, 1.0), (0.0, 0.0, 1.0)), "xy": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
           "xz": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)), "yz": ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))}
#: the movie formats, by file suffix
FORMATS = (".gif", ".mp4")
#: the channels an animation reads
REQUIRED = ("t", "body_names", "centreline", "centreline_body", "centreline_rigid")


class AnimationError(ValueError):
    """An animation that cannot be made: bad options, results or output; a one-line message."""


@dataclasses.dataclass(frozen=True)
class Frame:
    """One frame: the record ``step`` at time ``time`` (s), the text ``label`` drawn on it, the drawn
    centreline ``points`` (n_pts, 3; m) and the colour ``values`` (n_pts; None: coloured by body)."""

    step: int
    time: float
    label: str
    points: np.ndarray
    values: np.ndarray | None


def check_options(color: str = "body", camera: str = "auto", scale: float = 1.0, fps: float = 20.0,
                  every: int = 1) -> None:
    """AnimationError naming the option unless all are allowed."""
    if color not in COLORS:
        raise AnimationError(f"--color {color}: unknown; allowed: {', '.join(COLORS)}")
    if camera not in CAMERAS:
        raise AnimationError(f"--camera {camera}: unknown; allowed: {', '.join(CAMERAS)}")
    if not (math.isfinite(scale) and scale >= 0.0):
        raise AnimationError(f"--scale {scale:g}: must be a finite number >= 0 (1: true deflections)")
    if not (math.isfinite(fps) and 0.0 < fps <= 100.0):
        raise AnimationError(f"--fps {fps:g}: must be in (0, 100] frames per second")
    if every < 1:
        raise AnimationError(f"--every {every}: must be >= 1 (every K-th record)")


def check_output(path: pathlib.Path | str) -> pathlib.Path:
    """``path`` as a Path if a movie can be written there: suffix .gif or .mp4, not a directory, its
    directory writable (or creatable)."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise AnimationError(f"-o {path}: is a directory; name the movie file, e.g. {path / ('arm' + FORMATS[0])}")
    if path.suffix.lower() not in FORMATS:
        raise AnimationError(f"-o {path}: unknown movie format {path.suffix or '(no suffix)'!r}; "
                             f"allowed: {', '.join(FORMATS)}")
    if path.exists() and not path.is_file():
        raise AnimationError(f"-o {path}: is not a regular file; not replaced")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise AnimationError(f"-o {path}: {parent} is not a writable directory")
    if path.exists() and not os.access(path, os.W_OK):
        raise AnimationError(f"-o {path}: is not writable")
    return path


def load(npz_path: pathlib.Path | str) -> dict[str, np.ndarray]:
    """The entries of a results file with at least one record and the channels of :data:`REQUIRED`
    (AnimationError otherwise); an incomplete file (a run killed or failed) with a one-line warning."""
    path = pathlib.Path(npz_path)
    if not path.is_file():
        raise AnimationError(f"{path}: no such results file")
    status = viz.results_status(path)
    if status is None:
        raise AnimationError(f"{path}: not a dolfmb results file (an NPZ with format = '{viz.RESULTS_FORMAT}')")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = viz.load_results(path)
    if "t" not in results or results["t"].size == 0:
        raise AnimationError(f"{path}: holds no records (the incomplete marker of a run that stopped before its "
                             "first record)")
    for message in caught:
        warnings.warn(f"{message.message}; animating the records it has", UserWarning, stacklevel=2)
    missing = [key for key in REQUIRED if key not in results]
    if missing:
        raise AnimationError(f"{path}: lacks the channel(s) {', '.join(missing)} (written by an older dolfmb): "
                             "run the scene again")
    shape = results["centreline"].shape
    if len(shape) != 3 or shape[0] != results["t"].size or shape[1:] != results["centreline_rigid"].shape[1:]:
        raise AnimationError(f"{path}: centreline has shape {shape}, expected ({results['t'].size}, n_pts, 3)")
    return results


def field_values(results: dict[str, np.ndarray], color: str) -> np.ndarray | None:
    """The colour field ``color`` of :data:`FIELDS` at every record and point (n_t, n_pts), None for "body"."""
    if color == "body":
        return None
    channel, component, _ = FIELDS[color]
    if component is None:
        return np.linalg.norm(results["centreline"] - results["centreline_rigid"], axis=-1)
    if channel not in results:
        raise AnimationError(f"--color {color}: the results lack the channel {channel}")
    return np.asarray(results[channel], dtype=float)[..., component]


def _time_format(times: np.ndarray) -> str:
    """Enough decimals to tell the frame times apart (at least 2, at most 6)."""
    gaps = np.diff(times)
    gap = float(gaps[gaps > 0].min()) if np.any(gaps > 0) else 1.0
    return f".{min(6, max(2, math.ceil(-math.log10(gap) - 1e-9)))}f"


def frames(results: dict[str, np.ndarray], scale: float = 1.0, color: str = "body", every: int = 1) -> list[Frame]:
    """The frames of an animation of ``results`` (the entries of a results file): records 0, K, 2K, ...
    (``every`` = K) and always the last; points ``rigid + scale (centreline - rigid)``; label
    ``t = ... s`` (and the scale when it is not 1)."""
    check_options(color=color, scale=scale, every=every)
    t = np.asarray(results["t"], dtype=float)
    steps = list(range(0, t.size, every))
    if steps[-1] != t.size - 1:
        steps.append(t.size - 1)
    centre = np.asarray(results["centreline"], dtype=float)
    rigid = np.asarray(results["centreline_rigid"], dtype=float)
    values = field_values(results, color)
    fmt = _time_format(t[steps])
    suffix = f"   (deflection x{scale:g})" if scale != 1.0 else ""
    return [Frame(k, float(t[k]), f"t = {t[k]:{fmt}} s{suffix}", rigid[k] + scale * (centre[k] - rigid[k]),
                  None if values is None else values[k]) for k in steps]


def _colour_bar(color: str, shown: list[Frame]) -> dict | None:
    """The colour map and a fixed range over all frames for a field (signed fields: symmetric, diverging)."""
    if color == "body":
        return None
    values = np.concatenate([f.values for f in shown])
    unit = FIELDS[color][2]
    if color == "displacement":
        return {"title": f"elastic displacement [{unit}]", "cmap": "viridis", "clim": [0.0, float(values.max()) or 1.0],
                "n_labels": 3}
    top = float(np.abs(values).max()) or 1.0
    return {"title": f"{color} [{unit}]", "cmap": "coolwarm", "clim": [-top, top], "n_labels": 3}


def animate(npz_path: pathlib.Path | str, out_path: pathlib.Path | str, scale: float = 1.0, color: str = "body",
            camera: str = "auto", fps: float = 20.0, every: int = 1,
            window_size: tuple[int, int] = (960, 640)) -> tuple[pathlib.Path, int]:
    """Write the animation of the results file ``npz_path`` to ``out_path`` (.gif or .mp4).

    ``scale``: magnification of the elastic displacement about the rigid chain (module docstring);
    ``color``: "body" or a field of :data:`FIELDS` (fixed colour range over the movie); ``camera``: a
    preset of :data:`CAMERAS`, fixed over the movie, framing every drawn frame; ``fps``: frames per
    second; ``every``: every K-th record (and the last). ``window_size`` in pixels (a multiple of 16
    for MP4). The movie is written next to ``out_path`` and then moved there. Returns the path and the
    number of frames; AnimationError (one line) for bad options, results or output.
    """
    check_options(color, camera, scale, fps, every)
    out = check_output(out_path)
    results = load(npz_path)
    shown = frames(results, scale, color, every)
    names = [str(n) for n in np.atleast_1d(results["body_names"])]
    slices = viz._body_slices(results["centreline_body"])
    rigid = np.asarray(results["centreline_rigid"], dtype=float)
    all_points = np.concatenate([f.points for f in shown] + [rigid[f.step] for f in shown])
    radius, bounds = viz._extent(all_points)
    bar = _colour_bar(color, shown)
    direction, up = (viz._view_directions(all_points) if CAMERAS[camera] is None
                     else (np.array(v) for v in CAMERAS[camera]))
    import imageio.v2 as imageio

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.part{out.suffix}")
    options = ({"duration": 1000.0 / fps, "loop": 0} if out.suffix.lower() == ".gif"
               else {"fps": fps, "macro_block_size": 16})
    plotter = viz._plotter(window_size)
    try:
        plotter.add_axes(color="black")
        with imageio.get_writer(tmp, **options) as writer:
            for frame in shown:
                plotter.suppress_rendering = True  # one render per frame, by the screenshot
                plotter.clear()
                base = rigid[frame.step][slices[0][0]]
                viz._draw_chain(plotter, frame.points, slices, names, radius, base, reference=rigid[frame.step],
                                scalars=frame.values, bar=bar)
                plotter.add_text(frame.label, position="upper_edge", font_size=14, color="black")
                plotter.view_vector(direction, viewup=up)
                plotter.reset_camera(bounds=bounds)
                plotter.suppress_rendering = False
                plotter.render()
                writer.append_data(plotter.screenshot(return_img=True))
        os.replace(tmp, out)
    except OSError as exc:
        raise AnimationError(f"cannot write the movie {out}: {exc.strerror or exc}") from None
    finally:
        plotter.close()
        if tmp.exists():
            tmp.unlink()
    return out, len(shown)
