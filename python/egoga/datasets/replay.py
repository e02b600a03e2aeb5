"""The synthetic road driven along a recorded trajectory: a KITTI pose file's planar motions.

The built-in synthetic road (:mod:`egoga.datasets.synthetic`) is rendered from a camera that drives
the planar motions of ``ROOT/poses/NN.txt``, at the poses' own timestamps (``ROOT/times/NN.txt`` or
``ROOT/sequences/NN/times.txt`` when it covers every pose, else 10 Hz). A pose file needs no images,
so any KITTI sequence's whole drive can be run: its stops, its motorway stretches, its junctions,
its length. The road is an exact plane under a fixed mounting, so what such a run measures is the
method on that drive's motion, apart from what real images add (texture, things above the road,
the body's pitch). The car's lateral kinematics and the LUT come from the *other* pose files of
ROOT/poses, as for :class:`~egoga.datasets.kitti.KittiDataset`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from egoga.datasets.base import LutSource, sequence_id
from egoga.datasets.kitti import estimate_lateral, full_times, leave_one_out_lut_source
from egoga.datasets.synthetic import DEFAULT_CAMERA, SyntheticDataset
from egoga.errors import ConfigError, DataError


class ReplayDataset(SyntheticDataset):
    """The synthetic road along the planar motions of ``ROOT/poses/<sequence>.txt``.

    Args:
        root: a KITTI tree holding ``poses/`` (images are not read).
        sequence: the pose file's name, e.g. ``08``.
        max_frames: use only the first N poses.
        noise, supersample: the renderer's (:class:`SyntheticDataset`).
        seed: the road texture's seed (default: the sequence's number).
    """

    name = "replay"

    def __init__(self, root=None, sequence: str | None = None, max_frames=None, noise: float = 1.0,
                 supersample: int = 2, seed: int | None = None):
        from egoga import lut
        from egoga.config import T_vehicle_camera

        if root is None:
            raise ConfigError("the replay dataset needs --root (a KITTI tree holding poses/)")
        if sequence is None:
            raise ConfigError("the replay dataset needs --sequence (the pose file's name, e.g. 08)")
        self.root = Path(root)
        sequence = sequence_id(sequence)
        self.poses_path = self.root / "poses" / f"{sequence}.txt"
        if not self.poses_path.is_file():
            raise DataError(self.poses_path, "pose file not found")
        camera = DEFAULT_CAMERA
        T_vc = T_vehicle_camera(camera)
        motions, dt = lut.motions_from_kitti(self.poses_path, full_times(self.root, self.poses_path), T_vc)
        lever, crab, lateral_source = estimate_lateral(self.root / "poses", str(sequence), T_vc)
        if seed is None:
            seed = int(sequence) if str(sequence).isdigit() else 0
        super().__init__(frames=len(motions) + 1, seed=seed, noise=noise, supersample=supersample,
                         camera=replace(camera, lever_arm=lever, crab_angle=crab), max_frames=max_frames,
                         motions=motions, timestamps=np.concatenate([[0.0], np.cumsum(dt)]))
        self.sequence = str(sequence)
        self.lateral_source = lateral_source

    def lut_source(self, T_vehicle_camera: np.ndarray) -> LutSource:
        """Leave-one-sequence-out over ROOT/poses, as for KITTI; the synthetic trajectories' motions when
        ROOT/poses holds no other pose file."""
        found = leave_one_out_lut_source(self.root, self.sequence, T_vehicle_camera)
        return found if found is not None else super().lut_source(T_vehicle_camera)
