"""Animations (issue 12, item 3): ``dolfmb animate OUT.npz -o arm.gif|arm.mp4``.

On the results of a short run of a two-link arm (6 records): the frames are the selected records
(every K-th and the last), each labelled with its record's time, and draw rigid + s (centreline - rigid)
to round-off; the movies hold one image per frame, not blank, with the bodies' colours, the colour bar
of a field and the time text (dark pixels in the top strip that change from frame to frame). Bad
options, outputs and results files are one-line errors. ~25 s on one core with warm forms.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

import dolfmb  # noqa: F401
from dolfmb import cli
from dolfmb.simulate import simulate
from tests.scenes import loaded_arm
from tests.test_output_safety import assert_one_line_error, load

pytest.importorskip("pyvista")
imageio = pytest.importorskip("imageio.v3")

from dolfmb import animate as anim  # noqa: E402

BLUE, ORANGE = np.array([0x1F, 0x77, 0xB4]), np.array([0xFF, 0x7F, 0x0E])  # the first two body colours


@pytest.fixture(scope="module")
def arm_npz(tmp_path_factory):
    path = tmp_path_factory.mktemp("anim") / "arm.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the coarse step's accuracy warning
        simulate(loaded_arm(0.01, 0.05), path, progress=False)
    return path


def near(image: np.ndarray, colour: np.ndarray, tol: int = 40) -> float:
    """Share of the pixels within ``tol`` of ``colour`` (shading darkens and lightens the tubes)."""
    return float(np.mean(np.all(np.abs(image.astype(int) - colour) < tol, axis=-1)))


def test_frames_are_the_selected_records_with_their_times(arm_npz):
    r = load(arm_npz)
    assert r["t"].size == 6
    shown = anim.frames(r, every=2)
    assert [f.step for f in shown] == [0, 2, 4, 5]  # every 2nd record and the last
    for f in shown:
        value = float(re.fullmatch(r"t = ([0-9.]+) s", f.label).group(1))
        assert abs(value - r["t"][f.step]) <= 0.5e-2 and f.time == r["t"][f.step]
    assert len(anim.frames(r)) == 6 and len(anim.frames(r, every=10)) == 2


@pytest.mark.parametrize("scale", [0.0, 1.0, 7.5])
def test_scale_magnifies_about_the_rigid_chain(arm_npz, scale):
    r = load(arm_npz)
    centre, rigid = r["centreline"], r["centreline_rigid"]
    for f in anim.frames(r, scale=scale):
        k = f.step
        expected = rigid[k] + scale * (centre[k] - rigid[k])
        assert np.abs(f.points - expected).max() <= 1e-15 * np.abs(centre).max()
        if scale != 1.0:
            assert f.label.endswith(f"(deflection x{scale:g})")
    assert np.abs(centre - rigid).max() > 1e-3  # the scale has something to magnify


def test_field_colours(arm_npz):
    r = load(arm_npz)
    shown = anim.frames(r, color="M_z")
    assert all(np.array_equal(f.values, r["section_moments"][f.step][:, 2]) for f in shown)
    shown = anim.frames(r, color="displacement")
    assert np.allclose(shown[-1].values, np.linalg.norm(r["centreline"][-1] - r["centreline_rigid"][-1], axis=1),
                       rtol=0, atol=0)
    assert anim.frames(r)[0].values is None


def test_gif_frames_show_the_arm_the_time_and_the_colours(arm_npz, tmp_path):
    out, n = anim.animate(arm_npz, tmp_path / "arm.gif", scale=5.0, window_size=(480, 320))
    images = imageio.imread(out, index=None)
    assert n == 6 and images.shape == (6, 320, 480, 3)
    for image in images:
        background = np.median(image.reshape(-1, 3), axis=0)
        drawn = np.any(np.abs(image.astype(int) - background) > 25, axis=-1)
        assert background.min() > 240 and drawn.mean() > 0.01  # white, and not blank
        assert near(image, BLUE) > 0.001 and near(image, ORANGE) > 0.001  # both bodies in their colours
        assert np.mean(image[: int(0.1 * image.shape[0])] < 80) > 0.002  # dark text in the top strip
    top = images[:, : int(0.1 * images.shape[1])].astype(int)
    assert np.abs(top[0] - top[-1]).max() > 100  # the time text changes
    assert not list(tmp_path.glob(".*part*"))


def test_mp4_by_a_field(arm_npz, tmp_path):
    out, n = anim.animate(arm_npz, tmp_path / "arm.mp4", color="M_z", camera="iso", every=2, fps=10,
                          window_size=(480, 320))
    images = imageio.imread(out, index=None)
    assert n == 4 and images.shape == (4, 320, 480, 3)
    last = images[-1]
    # the coolwarm bar and tubes: saturated blue and red pixels, no body colours
    assert near(last, np.array([59, 76, 192])) > 1e-4 and near(last, np.array([180, 4, 38])) > 1e-4
    assert near(last, ORANGE) < 1e-5  # no body colours (the first body's blue is near coolwarm's)


def test_incomplete_results_are_animated_with_a_warning(arm_npz, tmp_path, capsys):
    r = load(arm_npz)
    part = {k: (v[:3] if k in ("t", "centreline", "centreline_rigid") else v) for k, v in r.items()}
    part["complete"] = np.array(False)
    np.savez(tmp_path / "part.npz", **part)
    assert cli.main(["animate", str(tmp_path / "part.npz"), "-o", str(tmp_path / "part.gif")]) == 0
    captured = capsys.readouterr()
    assert "wrote" in captured.out and "(3 frames)" in captured.out
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dolfmb: warning:") and "incomplete results" in lines[0]


def test_bad_input_is_one_line_errors(arm_npz, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("x")
    marker = tmp_path / "marker.npz"
    np.savez(marker, format=np.array("dolfmb-results"), complete=np.array(False), scene_sha256=np.array(""))
    old = tmp_path / "old.npz"
    np.savez(old, **{k: v for k, v in load(arm_npz).items() if k != "centreline_rigid"})
    npz, gif = str(arm_npz), str(tmp_path / "a.gif")
    cases = [
        (["animate", npz, "-o", gif, "--color", "M_x"], ("--color M_x", "unknown", "body, displacement", "M_z")),
        (["animate", npz, "-o", gif, "--camera", "top"], ("--camera top", "iso, xy, xz, yz")),
        (["animate", npz, "-o", str(tmp_path / "a.avi")], ("a.avi", "unknown movie format", ".gif, .mp4")),
        (["animate", npz, "-o", str(tmp_path / "notes.txt" / "a.gif")], ("notes.txt", "not a writable directory")),
        (["animate", npz, "-o", str(tmp_path)], ("is a directory",)),
        (["animate", npz, "-o", gif, "--fps", "0"], ("--fps 0",)),
        (["animate", npz, "-o", gif, "--scale", "-1"], ("--scale -1",)),
        (["animate", str(tmp_path / "notes.txt"), "-o", gif], ("notes.txt", "not a dolfmb results file")),
        (["animate", str(tmp_path / "gone.npz"), "-o", gif], ("gone.npz", "no such results file")),
        (["animate", str(marker), "-o", gif], ("marker.npz", "holds no records")),
        (["animate", str(old), "-o", gif], ("old.npz", "lacks the channel(s) centreline_rigid")),
    ]
    for argv, needles in cases:
        assert cli.main(argv) == cli.EXIT_SCENE, argv
        assert_one_line_error(capsys.readouterr().err, *needles)
    assert not (tmp_path / "a.gif").exists()
