"""Test helpers shared by several test files (imported as ``from helpers import ...``: pytest puts tests/ on the path)."""

from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter


class StopAfter(BaseCallback):
    """Returns False at its ``n_calls``-th call; counts the calls that come after it (there must be none)."""

    def __init__(self, n_calls: int):
        super().__init__()
        self.stop_at = n_calls
        self.calls_after_stop = 0

    def _on_step(self) -> bool:
        if self.n_calls > self.stop_at:
            self.calls_after_stop += 1
        return self.n_calls < self.stop_at


class CaptureWriter(KVWriter):
    """Keeps every dump of the logger."""

    def __init__(self) -> None:
        self.dumps: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))

    def close(self) -> None:
        pass
