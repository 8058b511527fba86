"""What every benchmark prints beside its figures: the machine, the date and the source."""

from __future__ import annotations

import datetime
import os
import platform

import felis
from felis.runs import cpu_model, source_commit


def machine() -> dict[str, object]:
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "date": datetime.date.today().isoformat(),
        "felis": felis.__version__,
        "source": source_commit(),
    }
