"""The settings ``deepterra reproduce`` runs with (``--profile``), each with the reductions it makes to the paper's,
which the report lists. Kept free of heavy imports: the CLI's help reads them."""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class Profile:
    name: str
    slip_runs: int
    slip_epochs: int
    slip_max_samples: int
    terrain_runs: int
    terrain_epochs: int
    terrain_per_class: int | None
    terrain_raw_size: int
    terrain_batch: int
    reductions: dict = field(default_factory=dict)
    proprio_runs: int = 10
    proprio_max_samples: int | None = None
    #: The paper's slip inputs the "beyond the paper" slip section sets beside proprio.
    slip_beyond_inputs: tuple[str, ...] = ("filtered", "raw")
    #: The motion study's protocols in the report (when drive/ is given), the leak-free one first.
    motion_protocols: tuple[str, ...] = ("session", "drive", "terrain")
    summary: str = ""


PROFILES = {
    "paper": Profile(
        "paper",
        10,
        35,
        15000,
        10,
        35,
        100,
        128,
        100,
        {"none": "the paper's settings"},
        summary="exact: hours on two CPU cores, minutes on a GPU",
    ),
    # (beyond the paper, terrain from proprioception: ten runs on every window)
    "quick": Profile(
        "quick",
        10,
        15,
        4000,
        10,
        8,
        40,
        32,
        16,
        {
            "runs": "10 per study and split, as the paper",
            "slip": "4,000 labelled samples instead of 15,000; 15 epochs instead of 35",
            "terrain": (
                "40 images per class instead of 100; 8 epochs instead of 35; raw pixels at 32 x 32 instead of "
                "128 x 128 (HOG, texture and the embedding still on 128 x 128); batch 16 instead of 100, so that the "
                "fewer images still give the nets a few hundred Adadelta steps; dtnet and lite0 in the "
                "beyond-the-paper section get the same (their own settings: 128 px, 40 and 12 epochs, batch 64 "
                "and 32)"
            ),
            "proprio": "terrain from proprioception (when borealtc/ is given): 3 runs on 6,000 windows instead of "
            "10 runs on all",
            "motion": "slip ahead (when drive/ is given): by session and DRIVE's protocol, not leaving a terrain out",
        },
        motion_protocols=("session", "drive"),
        proprio_runs=3,
        proprio_max_samples=6000,
        summary="every model and input, ten runs, reduced: about half an hour on two CPU cores with the public data",
    ),
}
# `make demo`: every section of quick, on a third of its runs
PROFILES["demo"] = replace(
    PROFILES["quick"],
    name="demo",
    slip_runs=3,
    slip_epochs=8,
    slip_max_samples=1000,
    terrain_runs=3,
    proprio_max_samples=3000,
    slip_beyond_inputs=("filtered",),
    motion_protocols=("drive",),
    summary="every section of quick on 3 runs each: the first look, under 2 min on two CPU cores",
    reductions={
        **PROFILES["quick"].reductions,
        "runs": "3 per study and split (one per test fraction: 30, 40 and 50 %) instead of 10",
        "slip": "1,000 labelled samples instead of 15,000; 8 epochs instead of 35; beyond the paper, proprio beside "
        "the filtered input only",
        "proprio": "terrain from proprioception (when borealtc/ is given): 3 runs on 3,000 windows instead of "
        "10 runs on all",
        "motion": "slip ahead (when drive/ is given): DRIVE's protocol only",
    },
)
