"""Scores stored with the trials: ``DATASET/scores.parquet``, so that every table can be recomputed without JAX.

`write_scores` writes one row per usable trial (in ``trials.jsonl`` order): its ``id`` (`Dataset.ids`), its
``object``, ``task`` and ``success`` (for a reader's eye; the tables read them from ``trials.jsonl``), and every
score column of `score_dataset` (the predictors and diagnostics, float64). The file's schema metadata (key
``jaxwork``) holds a JSON object: ``version`` (`jaxwork.version.__version__`), ``commit`` (`source_commit`, or
null), ``trials_sha256`` (of the ``trials.jsonl`` scored) and ``settings`` (how the scores were made:
perturbations, seed, force limit). `read_scores` reads it back and refuses scores that were made for another
``trials.jsonl``. Only numpy and pyarrow are imported here: no JAX.

``object_identity`` is not stored: it is no score of a trial but the training folds' success rate of its
object, which `tables.table` recomputes from the labels.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ..errors import JaxworkError
from ..io import atomic_open
from ..version import __version__, source_commit
from .dataset import DIAGNOSTICS, METRICS, PREDICTORS, Dataset

SCORES_FILE = "scores.parquet"
"""The stored scores' file name inside a dataset folder."""

_META_KEY = b"jaxwork"
_TEXT_COLUMNS = ("id", "object", "task")


def trials_digest(dataset: Dataset) -> str:
    """SHA-256 (hex) of the dataset's ``trials.jsonl``, as stored bytes."""
    return hashlib.sha256((Path(dataset.path) / "trials.jsonl").read_bytes()).hexdigest()


def provenance() -> dict:
    """What scored: ``{"version": jaxwork's version, "commit": the source commit or None}``."""
    return {"version": __version__, "commit": source_commit()}


def write_scores(dataset: Dataset, scores: dict, settings: dict | None = None) -> Path:
    """Write ``scores`` (columns aligned with ``dataset.rows``, as `score_dataset` returns them) to
    ``dataset.path / SCORES_FILE``, atomically (`jaxwork.io.atomic_open`). ``settings`` (JSON-able) says how
    they were made. Returns the path.

    Raises:
        JaxworkError: when a column is not one value per trial, or the file cannot be written.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = len(dataset.rows)
    names = [c for c in (*PREDICTORS, *DIAGNOSTICS) if c in scores]
    if any(m not in names for m in METRICS):
        raise JaxworkError(f"The scores to store must hold {', '.join(METRICS)}.")
    columns = {"id": dataset.ids(), "object": [row["object"] for row in dataset.rows],
               "task": [row["task"] for row in dataset.rows], "success": dataset.labels().tolist()}
    for name in names:
        values = np.asarray(scores[name], dtype=np.float64)
        if values.shape != (n,):
            raise JaxworkError(f"The score column {name} must hold one value per trial ({n}), got {values.shape}.")
        columns[name] = values
    meta = {**provenance(), "trials_sha256": trials_digest(dataset), "settings": dict(settings or {})}
    table = pa.table(columns).replace_schema_metadata({_META_KEY: json.dumps(meta).encode()})
    path = Path(dataset.path) / SCORES_FILE
    with atomic_open(path, binary=True, what="scores file") as f:
        pq.write_table(table, f)
    return path


def read_scores(dataset: Dataset) -> tuple[dict[str, np.ndarray], dict]:
    """The scores `write_scores` stored for ``dataset`` (columns aligned with ``dataset.rows``) and the file's
    metadata (``version``, ``commit``, ``trials_sha256``, ``settings``).

    Raises:
        JaxworkError: when the file is missing or unreadable, or was written for another ``trials.jsonl``
            (other bytes, or other trial ids).
    """
    import pyarrow.parquet as pq

    path = Path(dataset.path) / SCORES_FILE
    if not path.is_file():
        raise JaxworkError(f"{path} does not exist; write it first with --write-scores.")
    try:
        table = pq.read_table(path)
        meta = json.loads((table.schema.metadata or {})[_META_KEY])
    except (OSError, KeyError, ValueError) as e:
        raise JaxworkError(f"{path} is not a scores file of jaxwork.evaluate ({type(e).__name__}).") from None
    if meta.get("trials_sha256") != trials_digest(dataset):
        raise JaxworkError(f"{path} was written for another trials.jsonl; score the dataset again "
                           "(--write-scores).")
    if table.column("id").to_pylist() != dataset.ids():
        raise JaxworkError(f"The trial ids of {path} differ from those of trials.jsonl; score the dataset again.")
    scores = {name: table.column(name).to_numpy().astype(np.float64)
              for name in table.column_names if name not in (*_TEXT_COLUMNS, "success")}
    return scores, meta
