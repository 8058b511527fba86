"""What every benchmark prints beside its figures: the machine and the date."""

from __future__ import annotations

import datetime
import os
import platform

from felis.runs import cpu_model


def machine() -> dict[str, object]:
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "date": datetime.date.today().isoformat(),
    }
