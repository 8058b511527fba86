"""A process that ends with its parent: a served robot's process, a sweep's worker.

When the parent of a process dies, however it dies (SIGKILL included), the process is handed to
another parent (init, or a subreaper); :func:`on_parent_exit` notices that within ``every``
seconds and calls back, so that a run checkpoints and stops, or a served task writes its safe
command and stops, instead of running on with nobody to answer to.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable

__all__ = ["on_parent_exit"]


def on_parent_exit(callback: Callable[[], None], every: float = 0.25) -> threading.Event:
    """Calls ``callback`` once, from a daemon thread, when this process's parent has gone.
    Returns an event that, set, stops the watch."""
    parent = os.getppid()
    done = threading.Event()

    def watch() -> None:
        while not done.wait(every):
            if os.getppid() != parent:
                done.set()
                callback()

    threading.Thread(target=watch, name="felis-parent-watch", daemon=True).start()
    return done
