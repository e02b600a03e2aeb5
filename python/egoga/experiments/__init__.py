"""Reproductions of the paper's experiments, one module each (imported on demand, not here):
``egoga.experiments.kitti`` (Tables 2 and 3, Fig. 3/4, the LUT-length study),
``egoga.experiments.robustness`` (each disturbance of ``egoga.disturb`` against the clean run),
``egoga.experiments.indoor`` (the indoor suite and its loop-closure gap, Fig. 5)."""
