"""The errors a user can fix, as opposed to bugs.

A :class:`FelisError` says what is wrong with the input (a setting out of range, a run folder that
exists, a damaged checkpoint, an option that needs an extra package) and what to do about it; the
``felis`` command prints it as one line. Any other exception is a bug in felis and keeps its
traceback. Errors of the Rust core that are the user's (:class:`felis.CheckpointError`) are
listed in :data:`USER_ERRORS` beside it.
"""

from __future__ import annotations

from felis._core import CheckpointError

__all__ = ["USER_ERRORS", "FelisError", "FelisWarning", "RendererUnavailable"]


class FelisError(ValueError):
    """Bad input, with a message that names what is wrong and what to do.

    A :class:`ValueError`, so that code written against felis' earlier ``ValueError``\\s still
    catches it.
    """


class RendererUnavailable(FelisError, RuntimeError):
    """MuJoCo's OpenGL renderer cannot start on this machine (no display, no EGL or OSMesa):
    the machine's setup, told in one line, and a :class:`RuntimeError` as it always was."""


class FelisWarning(UserWarning):
    """Something the user should know that does not stop felis: a damaged checkpoint passed
    over for an older one, a run started over, deadlines missed in the real-time clock. The
    ``felis`` command prints it as one line."""


#: What the ``felis`` command reports as one line: the user's mistakes, not felis' bugs.
USER_ERRORS: tuple[type[Exception], ...] = (FelisError, CheckpointError)
