"""magvla data side: rig interfaces and drivers, teleoperation, the simulator, recording, labels and datasets."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("magvla")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
