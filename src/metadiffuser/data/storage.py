"""Datasets on disk in the Minari format: one Minari dataset per (task, quality).

Layout under a data root:
    index.json                                     family, task parameters, collection settings
    timing.json                                    how long the collection took (kept apart from the index, which
                                                   evaluations digest to identify the data)
    metadiffuser/<family>/task07-expert-v0/data/   a standard Minari dataset (HDF5 + metadata.json)

`minari.load_dataset` reads them when `MINARI_DATASETS_PATH` points at the root, and any
Minari dataset of the right spaces can be brought in with `import_minari`.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from metadiffuser.checkpoint import atomic_write_text
from metadiffuser.data.episodes import QUALITIES, DatasetError, Episode, TaskDataset
from metadiffuser.envs.base import Task, TaskFamily

INDEX = "index.json"
TIMING = "timing.json"


def dataset_id(family: str, task_index: int, quality: str) -> str:
    return f"metadiffuser/{family}/task{task_index:02d}-{quality}-v0"


@contextlib.contextmanager
def _minari_root(root: Path) -> Iterator[None]:
    """Point Minari's writer at `root` for the duration of a call (Minari reads the env var)."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _write_json_atomic(path: Path, obj: object) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2))


def write_collect_timing(root: Path, seconds: float, workers: int) -> None:
    """Record a finished collection's wall seconds and worker processes (for the cost of the tables built on it)."""
    _write_json_atomic(Path(root) / TIMING, {"seconds": seconds, "workers": workers})


def read_collect_timing(root: Path) -> dict | None:
    """What `write_collect_timing` kept, or None for data collected before collections were timed."""
    path = Path(root) / TIMING
    return json.loads(path.read_text()) if path.exists() else None


def read_index(root: Path) -> dict | None:
    _recover(Path(root))
    path = Path(root) / INDEX
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path} is not valid JSON ({e}); delete it and collect again") from e


def write_minari(root: Path, family: TaskFamily, ds: TaskDataset) -> str:
    """Write one task dataset as a Minari dataset; replaces an older copy of the same id."""
    import minari
    from minari.data_collector import EpisodeBuffer

    root = Path(root).resolve()
    did = dataset_id(family.name, ds.task.index, ds.quality)
    target = root / did
    if target.exists():
        shutil.rmtree(target)
    buffers = [
        EpisodeBuffer(
            id=i,
            observations=ep.observations,
            actions=ep.actions,
            rewards=list(map(float, ep.rewards)),
            terminations=list(map(bool, ep.terminations)),
            truncations=list(map(bool, ep.truncations)),
        )
        for i, ep in enumerate(ds.episodes)
    ]
    env = family.make_env(ds.task)
    with _minari_root(Path(root)), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(
            dataset_id=did,
            buffer=buffers,
            observation_space=env.observation_space,
            action_space=env.action_space,
            algorithm_name=f"metadiffuser-{ds.quality}",
            author="metadiffuser",
            author_email="metadiffuser@users.noreply",
            code_permalink="metadiffuser.data.collect",
            description=f"{family.name} task {ds.task.index} params={ds.task.params.tolist()} quality={ds.quality}",
        )
    env.close()
    return did


def read_minari(path: Path) -> list[Episode]:
    """Episodes of the Minari dataset stored at `path` (the folder holding `data/`)."""
    import minari

    data = Path(path) / "data"
    if not (data / "main_data.hdf5").exists() and not (data / "metadata.json").exists():
        raise DatasetError(f"no Minari dataset at {path} (expected {data}/metadata.json); run `metadiffuser collect` first")
    ds = minari.MinariDataset(str(data.resolve()))
    eps = []
    for e in ds.iterate_episodes():
        if not isinstance(e.observations, np.ndarray) or not isinstance(e.actions, np.ndarray):
            raise DatasetError(f"{path}: only flat Box observations and actions are supported")
        eps.append(
            Episode(
                observations=np.asarray(e.observations, dtype=np.float32),
                actions=np.asarray(e.actions, dtype=np.float32),
                rewards=np.asarray(e.rewards, dtype=np.float32),
                terminations=np.asarray(e.terminations, dtype=bool),
                truncations=np.asarray(e.truncations, dtype=bool),
            )
        )
    return eps


def save_collection(root: Path, family: TaskFamily, datasets: list[TaskDataset], settings: dict, extra: dict | None = None) -> None:
    """Write every dataset and the index into `<root>.partial`, then swap it in for `root`.

    Until the swap a kill leaves the previous collection untouched; during it (two renames)
    the previous one waits in `<root>.old` and is put back by the next `read_index`."""
    root = Path(root)
    partial, old = root.with_name(root.name + ".partial"), root.with_name(root.name + ".old")
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    entries = []
    for ds in datasets:
        did = write_minari(partial, family, ds)
        entries.append(
            {"id": did, "task": ds.task.index, "quality": ds.quality, "episodes": len(ds.episodes), "steps": ds.n_steps, "mean_return": ds.mean_return}
        )
    tasks = {str(ds.task.index): ds.task.params.tolist() for ds in datasets}
    index = {"family": family.describe(), "settings": settings, **(extra or {}), "tasks": tasks, "datasets": entries}
    _write_json_atomic(partial / INDEX, index)
    _recover(root)
    if old.exists():
        shutil.rmtree(old)
    if root.exists():
        os.replace(root, old)
    os.replace(partial, root)
    shutil.rmtree(old, ignore_errors=True)


def _recover(root: Path) -> None:
    """Put back a collection left in `<root>.old` by a kill between save_collection's renames."""
    old = root.with_name(root.name + ".old")
    if old.exists() and not root.exists():
        os.replace(old, root)


def load_task_dataset(root: Path, family: TaskFamily, task: Task, quality: str) -> TaskDataset:
    """Load and validate one dataset, checking it belongs to `family` and `task`."""
    root = Path(root)
    if quality not in QUALITIES:
        raise DatasetError(f"unknown data quality {quality!r}; expected one of {QUALITIES}")
    index = read_index(root)
    if index is None:
        raise DatasetError(f"no dataset index at {root / INDEX}; run `metadiffuser collect --env {family.name}` first")
    if index["family"]["name"] != family.name:
        raise DatasetError(f"{root} holds data of {index['family']['name']!r}, not {family.name!r}")
    stored = index["tasks"].get(str(task.index))
    if stored is None:
        raise DatasetError(f"{root} has no data for task {task.index} of {family.name}")
    if not np.allclose(stored, task.params):
        raise DatasetError(f"{root}: task {task.index} was collected with params {stored}, but the family now gives {task.params.tolist()}")
    path = root / dataset_id(family.name, task.index, quality)
    ds = TaskDataset(task, quality, read_minari(path))
    try:
        ds.validate(family.obs_dim, family.act_dim)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None
    return ds


def load_datasets(root: Path, family: TaskFamily, tasks: list[Task], quality: str) -> list[TaskDataset]:
    return [load_task_dataset(root, family, t, quality) for t in tasks]


def import_minari(src: Path, root: Path, family: TaskFamily, task: Task, quality: str) -> TaskDataset:
    """Bring your own data: copy an external Minari dataset in as `task`'s `quality` data."""
    ds = TaskDataset(task, quality, read_minari(Path(src)))
    try:
        ds.validate(family.obs_dim, family.act_dim)
    except DatasetError as e:
        raise DatasetError(f"{src} cannot be {family.name} data: {e}") from None
    index = read_index(Path(root)) or {"family": family.describe(), "settings": {"imported": True}, "tasks": {}, "datasets": []}
    did = write_minari(Path(root), family, ds)
    index["tasks"][str(task.index)] = task.params.tolist()
    index["datasets"] = [d for d in index["datasets"] if d["id"] != did] + [
        {"id": did, "task": task.index, "quality": quality, "episodes": len(ds.episodes), "steps": ds.n_steps, "mean_return": ds.mean_return}
    ]
    _write_json_atomic(Path(root) / INDEX, index)
    return ds

