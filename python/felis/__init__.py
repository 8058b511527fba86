"""felis: real-time learning of continuous control with actor-critics and experience replay."""

from felis._core import __version__

__all__ = ["__version__"]
