"""dolfmb.viz on a synthetic results NPZ (no solver needed).

The synthetic chain: two bodies swinging in the x-y plane, each bending in the
quarter-wave shape v(s) = a (1 - cos(pi s / 2L)) (root clamped to the body
frame) in its body y axis, plus a small z deflection; the second body is hinged
at the first one's tip. Optionally the second body is rigid (2 centreline
points, zero tip deflection).
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from dolfmb import viz


def make_chain_npz(
    path: pathlib.Path,
    n_t: int = 81,
    n_nodes: int = 21,
    rigid_second: bool = False,
    amplitude: float = 0.05,
) -> pathlib.Path:
    t = np.linspace(0.0, 2.0, n_t)
    omega = np.pi
    lengths = (1.0, 0.8)
    angles = (0.6 * np.sin(omega * t), 0.6 * np.sin(omega * t) + 0.8 * np.sin(omega * t + 0.5))
    amps_y = (amplitude * np.sin(2 * omega * t), -0.6 * amplitude * np.sin(3 * omega * t))  # undeformed at t = 0
    amps_z = (0.2 * amplitude * np.sin(omega * t), 0.1 * amplitude * np.sin(omega * t))

    centreline, body_of_point = [], []
    tip_u = np.zeros((n_t, 2, 3))
    tip_psi = np.zeros((n_t, 2, 3))
    tip_position = np.zeros((n_t, 2, 3))
    hinge = np.zeros((n_t, 3))
    for b in range(2):
        length = lengths[b]
        flexible = not (b == 1 and rigid_second)
        s = np.linspace(0.0, length, n_nodes if flexible else 2)
        shape = 1.0 - np.cos(0.5 * np.pi * s / length)  # 0 and slope 0 at the hinge, 1 at the tip
        e1 = np.stack([np.cos(angles[b]), np.sin(angles[b]), np.zeros(n_t)], axis=1)
        e2 = np.stack([-np.sin(angles[b]), np.cos(angles[b]), np.zeros(n_t)], axis=1)
        e3 = np.array([0.0, 0.0, 1.0])
        ay = amps_y[b] if flexible else np.zeros(n_t)
        az = amps_z[b] if flexible else np.zeros(n_t)
        pts = (
            hinge[:, None, :]
            + s[None, :, None] * e1[:, None, :]
            + (ay[:, None] * shape[None, :])[:, :, None] * e2[:, None, :]
            + (az[:, None] * shape[None, :])[:, :, None] * e3[None, None, :]
        )
        centreline.append(pts)
        body_of_point.append(np.full(s.size, b))
        tip_u[:, b, 1], tip_u[:, b, 2] = ay, az
        tip_position[:, b] = pts[:, -1]
        hinge = pts[:, -1]  # next body hinged at this tip

    a0 = amps_y[0]
    strain = 0.5 * 2.0e3 * (a0**2 + (0 if rigid_second else amps_y[1] ** 2))
    kinetic = 0.5 * 3.0 * (0.6 * omega * np.cos(omega * t)) ** 2
    work = kinetic + strain - kinetic[0] - strain[0] + 1e-4 * t  # small drift
    np.savez(
        path,
        t=t,
        body_names=np.array(["upper_arm", "forearm"]),
        tip_u=tip_u,
        tip_psi=tip_psi,
        tip_position=tip_position,
        centreline=np.concatenate(centreline, axis=1),
        centreline_body=np.concatenate(body_of_point),
        kinetic=kinetic,
        strain=strain,
        work=work,
    )
    return path


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def read_png(path: pathlib.Path) -> np.ndarray:
    from matplotlib.image import imread

    assert path.is_file(), f"{path} was not written"
    assert path.read_bytes()[:8] == PNG_MAGIC, f"{path} is not a PNG"
    return imread(path)


def assert_not_blank(img: np.ndarray) -> None:
    rgb = img[..., :3].astype(float)
    assert rgb.var() > 0.0, "image is uniform"
    background = np.median(rgb.reshape(-1, 3), axis=0)
    drawn = np.any(np.abs(rgb - background) > 0.1, axis=-1)
    assert drawn.mean() > 0.005, f"only {drawn.mean():.2%} of the pixels differ from the background"


@pytest.fixture
def chain_npz(tmp_path: pathlib.Path) -> pathlib.Path:
    return make_chain_npz(tmp_path / "chain.npz")


# ---------------------------------------------------------------- pure numpy


def test_elastic_offsets_zero_for_rigid_motion(tmp_path):
    path = make_chain_npz(tmp_path / "rigid.npz", amplitude=0.0)
    r = viz.load_results(path)
    for step in (0, 10, -1):
        off = viz.elastic_offsets(r["centreline"], r["centreline_body"], step)
        assert np.abs(off).max() < 1e-12


def test_elastic_offsets_see_bending(chain_npz):
    r = viz.load_results(chain_npz)
    step = 10  # sin(2 pi t) is 1 at t = 0.25
    off = viz.elastic_offsets(r["centreline"], r["centreline_body"], step)
    body = r["centreline_body"]
    assert np.abs(off[body == 0]).max() > 5e-3
    # the hinge stays in place
    first = [np.flatnonzero(body == b)[0] for b in range(2)]
    assert np.abs(off[first]).max() < 1e-12


def test_elastic_offsets_match_tip_deflection(chain_npz):
    r = viz.load_results(chain_npz)
    body = r["centreline_body"]
    for step in (10, 25, 60):
        off = viz.elastic_offsets(r["centreline"], body, step)
        for b in range(2):
            tip = np.flatnonzero(body == b)[-1]
            expected = np.linalg.norm(r["tip_u"][step, b])
            assert np.linalg.norm(off[tip]) == pytest.approx(expected, rel=0.02, abs=1e-4)


def test_rigid_body_has_no_offset(tmp_path):
    path = make_chain_npz(tmp_path / "mixed.npz", rigid_second=True)
    r = viz.load_results(path)
    body = r["centreline_body"]
    assert (body == 1).sum() == 2
    off = viz.elastic_offsets(r["centreline"], body, 10)
    assert np.abs(off[body == 1]).max() < 1e-12


def test_missing_keys_are_reported(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, t=np.linspace(0, 1, 5))
    with pytest.raises(ValueError, match="missing key"):
        viz.plot_tips(bad, tmp_path / "x.png")
    with pytest.raises(ValueError, match="centreline"):
        viz.render_chain(bad, tmp_path / "x.png")


# ---------------------------------------------------------------- matplotlib


@pytest.mark.parametrize("rigid_second", [False, True])
def test_plot_tips_writes_png(tmp_path, rigid_second):
    pytest.importorskip("matplotlib")
    npz = make_chain_npz(tmp_path / "chain.npz", rigid_second=rigid_second)
    out = viz.plot_tips(npz, tmp_path / "sub" / "tips.png")
    assert out == tmp_path / "sub" / "tips.png"
    img = read_png(out)
    assert img.shape[:2] == (7 * 120, 9 * 120)
    assert_not_blank(img)


# ---------------------------------------------------------------- pyvista


def test_render_chain_size_and_content(chain_npz, tmp_path):
    pytest.importorskip("pyvista")
    out = viz.render_chain(chain_npz, tmp_path / "chain.png", step=10, window_size=(640, 400))
    img = read_png(out)
    assert img.shape[:2] == (400, 640)
    assert_not_blank(img)


def test_render_chain_by_deflection_scaled(chain_npz, tmp_path):
    pytest.importorskip("pyvista")
    out = viz.render_chain(
        chain_npz, tmp_path / "defl.png", step=-1, scale=5.0, window_size=(500, 500), color_by="deflection"
    )
    img = read_png(out)
    assert img.shape[:2] == (500, 500)
    assert_not_blank(img)


def test_render_chain_rejects_bad_arguments(chain_npz, tmp_path):
    with pytest.raises(IndexError):
        viz.render_chain(chain_npz, tmp_path / "x.png", step=1000)
    with pytest.raises(ValueError, match="color_by"):
        viz.render_chain(chain_npz, tmp_path / "x.png", color_by="rainbow")
    assert not (tmp_path / "x.png").exists()
