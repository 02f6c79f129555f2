"""
Readers of what a zoo run leaves in its folder, for ``sb3-course compare``: the training episodes of its
``*.monitor.csv`` files and the evaluations of its ``evaluations.npz``, whatever a short or odd run holds (an env that
finished no episode, one evaluation, NaN returns), and the conversion of a result to strict JSON.
"""

import contextlib
import csv
import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.monitor import get_monitor_files


def _monitor_file(path: Path) -> tuple[float, list[tuple[float, int, float]]] | None:
    """
    :param path: a ``*.monitor.csv`` of SB3's ``Monitor`` (a ``#{"t_start": ...}`` line, the ``r,l,t`` header, a row
        per finished episode: return, length, seconds since ``t_start``)
    :return: ``t_start`` and the complete rows (a row being written, without its end of line, or not numbers, is left
        out); None when the file is not a monitor file (empty, no ``#{"t_start": ...}`` line)
    """
    with open(path, newline="", errors="replace") as file:
        first = file.readline()
        try:
            t_start = float(json.loads(first[1:])["t_start"]) if first.startswith("#") else math.nan
        except (ValueError, KeyError, TypeError):
            t_start = math.nan
        lines = file.read().splitlines(keepends=True)
    if not math.isfinite(t_start):
        return None
    # a last row without its end of line is still being written (or was cut short)
    if lines and not lines[-1].endswith("\n"):
        lines.pop()
    rows = []
    # csv.Error (a NUL, a huge field): the file is not SB3's beyond that point
    with contextlib.suppress(csv.Error):
        for row in csv.DictReader(lines):
            try:
                episode = float(row["r"]), int(float(row["l"])), float(row["t"])
            except (KeyError, TypeError, ValueError, OverflowError):
                continue
            if math.isfinite(episode[2]) and episode[1] >= 0:
                rows.append(episode)
    return t_start, rows


def read_monitor(save_path: Path) -> dict[str, Any] | None:
    """
    The training episodes of a zoo run, from the ``*.monitor.csv`` of each of its training envs. As SB3's
    ``load_results`` (episodes sorted by end time, ``t`` from the earliest ``t_start``), but file by file: an env that
    finished no episode (its file holds only the header) adds none, instead of leaving columns without a numeric type,
    and a file that is not a monitor file is counted, not read.

    :param save_path: the zoo run's folder
    :return: None without monitor files, else ``returns``, ``lengths``, ``t`` (plain lists), ``envs`` (monitor
        files), ``envs_without_episode`` (files with no finished episode, unreadable ones included)
    """
    files = sorted(get_monitor_files(str(save_path)))
    if not files:
        return None
    read = [_monitor_file(Path(path)) for path in files]
    t_starts = [content[0] for content in read if content is not None]
    origin = min(t_starts, default=0.0)
    episodes = [(r, length, round(t_start + t - origin, 3)) for t_start, rows in filter(None, read) for r, length, t in rows]
    episodes.sort(key=lambda episode: episode[2])
    return {
        "returns": [episode[0] for episode in episodes],
        "lengths": [episode[1] for episode in episodes],
        "t": [episode[2] for episode in episodes],
        "envs": len(files),
        "envs_without_episode": sum(content is None or not content[1] for content in read),
    }


def read_evaluations(path: Path) -> dict[str, list[Any]]:
    """
    :param path: an ``evaluations.npz`` of the zoo's ``EvalCallback``
    :return: ``timesteps``, ``results`` (per evaluation, its episodes' returns) and ``ep_lengths``, as plain lists
    :raises ValueError: naming the file, when it is not such a file (unreadable, missing arrays, shapes that differ)
    """
    try:
        with np.load(path) as data:
            timesteps, results, lengths = (np.asarray(data[key]) for key in ("timesteps", "results", "ep_lengths"))
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as error:
        raise ValueError(f"{path}: not an evaluations.npz of the zoo's EvalCallback ({error})") from None
    # one evaluation per timestep, each a row of episodes (one episode per evaluation may come as a vector)
    results, lengths = (a[:, None] if a.ndim == 1 and len(a) == len(timesteps) else a for a in (results, lengths))
    if timesteps.ndim != 1 or results.ndim != 2 or len(results) != len(timesteps) or lengths.shape != results.shape:
        raise ValueError(
            f"{path}: expected timesteps (n,) and results, ep_lengths (n, episodes), "
            f"got {timesteps.shape}, {results.shape}, {lengths.shape}"
        )
    return {"timesteps": timesteps.tolist(), "results": results.tolist(), "ep_lengths": lengths.tolist()}


def finite_or_none(value: Any) -> Any:
    """:return: ``value`` with every non-finite float (NaN, inf) in it, at any depth of lists and dicts, as None"""
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: finite_or_none(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(item) for item in value]
    return value
