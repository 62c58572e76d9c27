"""labkit: RGB-D scanning and monocular depth estimation, reproducible on a simulated rig.

The package is flat by topic (the README's "The package"; docs/guide.md in full):

- :mod:`labkit.camera`   intrinsics, frames, back-projection, poses
- :mod:`labkit.io`       every file format (depth PNG, calibration.npz, meshes, trajectories)
- :mod:`labkit.datasets` named datasets resolved from data roots
- :mod:`labkit.cli`      ``python -m labkit ...``
"""

from labkit.errors import (
    ConfigError,
    DataFormatError,
    DatasetNotFoundError,
    DeviceError,
    LabkitError,
)

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "DataFormatError",
    "DatasetNotFoundError",
    "DeviceError",
    "LabkitError",
    "__version__",
]
