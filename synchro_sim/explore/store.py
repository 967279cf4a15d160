"""Results streamed to disk as batches finish: Parquet parts under ``DIR/runs/``.

Each finished batch is one Parquet file (written to a temporary name, then
renamed, so a crash or Ctrl-C never leaves half a file), with the sample
index, the factor values and the outputs. ``DIR/runs/study.json`` records the
study's fingerprint; ``--resume`` reads the parts of the same study and
computes only the samples that are missing.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


class ResultStore:
    """Parquet parts of one study in ``root/runs``.

    Parameters
    ----------
    root : path
        The study's output folder.
    fingerprint : str
        :meth:`~synchro_sim.explore.spec.Study.fingerprint`; a resumed folder must hold the same.
    keys, outputs : sequence of str
        Factor and output names (the columns).
    resume : bool
        Keep and reuse the parts already there; otherwise they are removed first.
    """

    def __init__(self, root, fingerprint: str, keys, outputs, *, resume: bool):
        self.dir = Path(root) / "runs"
        self.keys = tuple(keys)
        self.outputs = tuple(outputs)
        manifest = self.dir / "study.json"
        if resume and manifest.exists():
            try:
                held = json.loads(manifest.read_text()).get("fingerprint")
            except (OSError, ValueError):
                held = None
            if held != fingerprint:
                raise ValueError(f"--resume: {self.dir} holds the results of another study (fingerprint {held}, "
                                 f"this one is {fingerprint}); use another --out or drop --resume")
        else:
            self.dir.mkdir(parents=True, exist_ok=True)
            for part in self.dir.glob("*.parquet"):
                part.unlink()
            manifest.write_text(json.dumps({"fingerprint": fingerprint, "keys": list(self.keys),
                                            "outputs": list(self.outputs)}, indent=2))

    def write(self, group: str, index: np.ndarray, X: np.ndarray, Y: np.ndarray) -> Path:
        """One finished batch (samples ``index`` of ``group``) as one Parquet file."""
        cols = {"sample": pa.array(np.asarray(index, dtype=np.int64))}
        cols.update({f"x:{k}": pa.array(np.asarray(X)[:, j], type=pa.float64()) for j, k in enumerate(self.keys)})
        cols.update({n: pa.array(np.asarray(Y)[:, j], type=pa.float64()) for j, n in enumerate(self.outputs)})
        path = self.dir / f"{group}-{int(index[0]):09d}.parquet"
        tmp = path.with_suffix(".parquet.tmp")
        pq.write_table(pa.table(cols), tmp)
        os.replace(tmp, path)
        return path

    def read(self, group: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(index, X, Y) of the samples of ``group`` already on disk, sorted by index."""
        parts = sorted(self.dir.glob(f"{group}-*.parquet"))
        if not parts:
            return (np.zeros(0, dtype=np.int64), np.zeros((0, len(self.keys))), np.zeros((0, len(self.outputs))))
        table = pa.concat_tables([pq.read_table(p) for p in parts])
        index = table.column("sample").to_numpy()
        X = np.column_stack([table.column(f"x:{k}").to_numpy() for k in self.keys]) if self.keys else \
            np.zeros((len(index), 0))
        Y = np.column_stack([table.column(n).to_numpy() for n in self.outputs])
        order = np.argsort(index, kind="stable")
        return index[order], X[order], Y[order]
