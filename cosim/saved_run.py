"""A saved run as the figures read it: the rows of ``results.csv`` by column name, and ``summary.json``.

Light on purpose (numpy only): the CLI plans a run's figures with it without
importing matplotlib, which only the processes that draw import.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from cosim.recorder import read_results_csv


class Results:
    """A saved run: columns by name, plus the run's metadata from summary.json.

    ``table`` (names, rows) is the content of ``results.csv`` when the caller has it
    in memory (``tentacle-cosim run`` does); otherwise the file is read.
    """

    def __init__(self, directory: Path, table: tuple[list[str], np.ndarray] | None = None) -> None:
        self.directory = Path(directory)
        self.names, self.data = table if table is not None else read_results_csv(self.directory)
        summary_path = self.directory / "summary.json"
        self.summary: dict[str, Any] = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        self.meta: dict[str, Any] = self.summary.get("meta", {})
        self.t = self.data[:, 0]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, 1 + self.names.index(name)]

    def has(self, name: str) -> bool:
        return name in self.names


def followed_element(meta: dict[str, Any]) -> tuple[int, int]:
    """The (arm, element) the figures follow: the scenario's ``metrics.arm`` and ``metrics.element``."""
    return int(meta.get("arm", 1)), int(meta.get("element", 5))
