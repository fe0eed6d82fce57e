"""Running demos from the tests: the subprocess environment, failure reports, PNG checks."""

from __future__ import annotations

import os
import pathlib
import subprocess

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TIMEOUT = 600  # s; generous for a cold JIT cache on a slow machine


def env() -> dict[str, str]:
    """The test session's environment (off-screen settings from conftest) with the source tree importable."""
    out = dict(os.environ)
    out["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [out.get("PYTHONPATH")])])
    out.setdefault("MPLBACKEND", "Agg")
    return out


def explain(res: subprocess.CompletedProcess) -> str:
    """Exit code and the tails of stdout and stderr, for an assertion message."""
    return f"exit {res.returncode}\n--- stdout ---\n{res.stdout[-6000:]}\n--- stderr ---\n{res.stderr[-4000:]}"


def assert_png(path: pathlib.Path, min_bytes: int = 10_000, min_drawn: float = 0.005) -> np.ndarray:
    """``path`` is a PNG of some size with a share of pixels off the background; returns its RGB."""
    from matplotlib.image import imread

    assert path.is_file(), f"{path} was not written"
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert len(data) > min_bytes, f"{path} is only {len(data)} bytes"
    rgb = imread(path)[..., :3].astype(float)
    assert rgb.var() > 0.0, f"{path} is uniform"
    background = np.median(rgb.reshape(-1, 3), axis=0)
    drawn = np.any(np.abs(rgb - background) > 0.1, axis=-1)
    assert drawn.mean() > min_drawn, f"{path}: only {drawn.mean():.2%} of the pixels differ from the background"
    return rgb
