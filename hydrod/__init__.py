"""hydrod: the controller daemon of a hydraulic cylinder test rig."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("hydrod")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
