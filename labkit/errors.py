"""Exception types raised by labkit.

Every error raised for bad user input is a :class:`LabkitError` (or a subclass) whose message
names the offending file or parameter and says how to fix it.
"""

from __future__ import annotations


class LabkitError(Exception):
    """Base class of every error labkit raises on purpose."""


class ConfigError(LabkitError, ValueError):
    """A parameter or configuration value is wrong (names the parameter and the fix)."""


class DataFormatError(LabkitError, ValueError):
    """A file exists but its content is not what the reader expects (names the file)."""


class DatasetNotFoundError(LabkitError, FileNotFoundError):
    """A named dataset is in none of the data roots and cannot be downloaded."""


class DeviceError(LabkitError, RuntimeError):
    """A device (camera, servo, rover) failed or answered something unexpected."""


class LabkitWarning(UserWarning):
    """Something labkit repaired or assumed on the user's behalf (names what and by how much)."""


class CaptureWriteError(LabkitError, OSError):
    """A capture session could not write a frame (disk full, I/O error; names the path).

    The frames written before it are safe; ``errno`` is the operating system's.
    """
