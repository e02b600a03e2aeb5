"""Users' own logs and the mistakes they hold: each gives a typed error naming the file and the problem
(through the CLI one line on stderr, exit code 2 and no result folder), or is read as meant; never a
traceback, a silently shifted frame or a result folder of old and new files mixed.

Every log is generated here (Pillow PNGs of smooth noise); nothing needs the KITTI data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from egoga.cli import app
from egoga.datasets import FolderDataset, KittiDataset
from egoga.errors import ConfigError

W, H = 160, 64
P0 = "P0: 150 0 80 0 0 150 20 0 0 0 1 0\n"
K = "K: 150 0 80 0 150 20 0 0 1\n"
runner = CliRunner()


def _texture(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = Image.fromarray(rng.integers(0, 256, (H // 4, W // 4), dtype=np.uint8))
    return np.asarray(small.resize((W, H), Image.BILINEAR))


def _poses_text(n: int, step: float = 1.0) -> str:
    """KITTI poses of a camera moving ``step`` m forward a frame."""
    return "".join(f"1 0 0 0 0 1 0 0 0 0 1 {step * i}\n" for i in range(n))


def _folder(tmp_path: Path, n: int = 4, names=None, calib: str = K, name: str = "log") -> Path:
    root = tmp_path / name
    root.mkdir()
    for i, stem in enumerate(names or [f"img_{i:03d}" for i in range(n)]):
        Image.fromarray(_texture(i)).save(root / f"{stem}.png")
    (root / "calib.txt").write_text(calib)
    return root


def _kitti(tmp_path: Path, n: int = 4, seq: str = "00", other: bool = True) -> Path:
    """ROOT/sequences/SEQ/{image_0, calib.txt, times.txt}, ROOT/poses/SEQ.txt and (``other``) 01.txt."""
    d = tmp_path / "sequences" / seq
    (d / "image_0").mkdir(parents=True)
    for i in range(n):
        Image.fromarray(_texture(i)).save(d / "image_0" / f"{i:06d}.png")
    (d / "calib.txt").write_text(P0)
    (d / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n)))
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / f"{seq}.txt").write_text(_poses_text(n, 0.7))
    if other:
        (tmp_path / "poses" / "01.txt").write_text(_poses_text(40, 1.0))
    return d


def _one_line_error(res, *fragments: str) -> str:
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr  # one line, no traceback
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


# -- 1. --max-frames ---------------------------------------------------------------------------

@pytest.mark.parametrize("n", [0, -2])
def test_max_frames_below_one_is_refused(tmp_path, n):
    """-n 0 crashed (IndexError) and -n -2 dropped the last two frames as a slice does."""
    _kitti(tmp_path)
    out = tmp_path / "out"
    res = runner.invoke(app, ["run", "-d", "kitti", "-r", str(tmp_path), "-s", "00", "-n", str(n), "-o", str(out),
                              "--device", "cpu", "--no-plot"])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert not out.exists()
    with pytest.raises(ConfigError, match="max_frames must be a whole number of frames, at least 1"):
        KittiDataset(root=tmp_path, sequence="00", max_frames=n, pitch=0.01, height=1.65)
    with pytest.raises(ConfigError, match="max_frames must be a whole number of frames, at least 1"):
        FolderDataset(root=_folder(tmp_path), max_frames=n)
