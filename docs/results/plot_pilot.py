"""The pilot's learning curve: `python docs/results/plot_pilot.py` (reads the CSV beside it)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

HERE = Path(__file__).parent
data = np.genfromtxt(HERE / "pilot-replaying-bac-seed0.csv", delimiter=",", names=True)
minutes = data["robot_time"] / 60
window = 20
smooth = np.convolve(data["mean_speed"], np.ones(window) / window, mode="valid")
fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
ax.plot(minutes, data["mean_speed"], ".", ms=2, color="0.7", label="one trial")
ax.plot(minutes[window - 1 :], smooth, color="C0", label=f"mean of {window} trials")
ax.set_xlabel("robot time (minutes)")
ax.set_ylabel("mean speed per trial (m/s)")
ax.set_title("Replaying BAC, paper settings, felis/HalfCheetah-v0, seed 0")
ax.grid(alpha=0.3)
ax.legend(loc="upper left")
fig.tight_layout()
fig.savefig(HERE / "pilot-replaying-bac-seed0.png")
