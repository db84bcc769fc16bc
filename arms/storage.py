"""The stored signals of a run: every ``simulation.store_every``-th sample, kept as the run goes.

Nothing here is allocated for the whole run: a run's memory does not grow with its length
beyond what it keeps.

- :class:`MemoryStore` keeps the stored rows in memory, chunk by chunk, and joins them once at
  the end (a run through the API without an output folder).
- :class:`DiskStore` appends them to one raw file per signal in the run's folder as the chunks
  come (``.signals-partial/``, with ``layout.json`` saying what each holds), and at the end
  writes ``signals.npz`` from them, block by block, and removes them: a run of any length holds
  the same memory, and a run that is killed leaves its rows readable on disk.

``signals.npz`` is written byte for byte reproducibly (fixed zip dates, no compression), by
:func:`save_npz` for arrays in memory and by :meth:`DiskStore.close` for streamed ones: the same
member writer, so both give the same bytes for the same rows.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np

__all__ = ["MemoryStore", "DiskStore", "NpzSignals", "save_npz", "PARTIAL"]

PARTIAL = ".signals-partial"  # the folder of a DiskStore's raw files, inside the run's folder
_BLOCK = 1 << 24  # bytes copied at a time from a raw file into the npz
_DATE = (1980, 1, 1, 0, 0, 0)  # every member's date: same rows, same bytes


def _write_member(zf: zipfile.ZipFile, name: str, dtype: np.dtype, shape: tuple, blocks: Iterable[bytes]) -> None:
    """One ``name.npy`` member of an npz: the .npy header of (dtype, shape), then the data blocks."""
    info = zipfile.ZipInfo(f"{name}.npy", date_time=_DATE)
    with zf.open(info, "w", force_zip64=True) as fh:
        header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": shape}
        np.lib.format.write_array_header_1_0(fh, header)
        for block in blocks:
            fh.write(block)


def save_npz(path, arrays: Mapping[str, np.ndarray]) -> None:
    """Like ``np.savez`` but deterministic: same arrays, same bytes (zip entries carry a fixed date
    instead of the current time).  Readable by ``np.load``."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            a = np.ascontiguousarray(arr)
            _write_member(zf, name, a.dtype, a.shape, [a.tobytes()] if a.size else [])


class _Store:
    """Every ``stride``-th sample of a run (counted over the whole run), in ``dtype`` (time in float64)."""

    def __init__(self, stride: int, dtype: str):
        self.stride, self.dtype = int(stride), np.dtype(dtype)
        self.rows = 0
        self.shapes: dict[str, tuple[tuple[int, ...], np.dtype]] = {}

    def _dtype(self, name: str) -> np.dtype:
        return np.dtype(np.float64) if name == "time" else self.dtype

    def update(self, k0: int, view: Mapping[str, np.ndarray]) -> None:
        """Take the rows of a chunk from sample k0 that fall on the storage grid."""
        first = (-k0) % self.stride
        n = 0
        for name, arr in view.items():
            rows = np.asarray(arr[first :: self.stride], dtype=self._dtype(name))  # (may be a view of the chunk)
            if name not in self.shapes:
                self.shapes[name] = (rows.shape[1:], rows.dtype)
            n = rows.shape[0]
            if n:
                self._append(name, rows)
        self.rows += n

    def _append(self, name: str, rows: np.ndarray) -> None:
        raise NotImplementedError

    def _empty(self, shapes: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {name: np.empty((0, *a.shape[1:]), self._dtype(name)) for name, a in shapes.items()}


class MemoryStore(_Store):
    """The stored rows in memory: the chunks' rows as they come, joined once at the end."""

    def __init__(self, stride: int, dtype: str):
        super().__init__(stride, dtype)
        self._parts: dict[str, list[np.ndarray]] = {}
        self._joined: dict[str, np.ndarray] | None = None

    def _append(self, name: str, rows: np.ndarray) -> None:
        self._parts.setdefault(name, []).append(np.array(rows, copy=True))  # the chunk's buffer is reused

    def signals(self, shapes: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The stored rows by name (empty arrays of the right shape if nothing was stored)."""
        if self._joined is None:
            out = self._empty(shapes)
            for name in list(self._parts):
                out[name] = np.concatenate(self._parts.pop(name))  # one signal at a time: memory stays ~1x
            self._joined = out
        return self._joined

    def close(self, shapes: Mapping[str, np.ndarray] | None = None) -> None:
        """Nothing to write: the rows are joined when :meth:`signals` is first asked."""


class NpzSignals(Mapping):
    """The signals of a ``signals.npz``, each read from the file the first time it is asked for."""

    def __init__(self, path: Path):
        self.path = Path(path)
        with np.load(self.path) as z:
            self._names = list(z.files)
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._cache:
            if name not in self._names:
                raise KeyError(name)
            with np.load(self.path) as z:
                self._cache[name] = z[name]
        return self._cache[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


class DiskStore(_Store):
    """The stored rows appended to raw files in ``folder/.signals-partial`` as the run goes, then
    written into ``folder/signals.npz`` by :meth:`close` (see the module)."""

    def __init__(self, folder: Path, stride: int, dtype: str):
        super().__init__(stride, dtype)
        self.folder = Path(folder)
        self.partial = self.folder / PARTIAL
        if self.partial.exists():
            shutil.rmtree(self.partial)
        self.partial.mkdir(parents=True)
        self._files: dict[str, object] = {}
        self.path = self.folder / "signals.npz"

    def _append(self, name: str, rows: np.ndarray) -> None:
        fh = self._files.get(name)
        if fh is None:
            fh = self._files[name] = open(self.partial / f"{name}.raw", "wb")  # noqa: SIM115 - closed in close()
            self._write_layout()
        np.ascontiguousarray(rows).tofile(fh)

    def _write_layout(self) -> None:
        """``layout.json``: the row shape and dtype of every raw file (to read them after a crash)."""
        layout = {
            n: {"row_shape": list(s), "dtype": np.lib.format.dtype_to_descr(d)} for n, (s, d) in self.shapes.items()
        }
        (self.partial / "layout.json").write_text(json.dumps(layout))

    def close(self, shapes: Mapping[str, np.ndarray] | None = None) -> Path:
        """Write ``signals.npz`` from the raw files (every signal, in the order they came) and remove them."""
        for fh in self._files.values():
            fh.close()
        names = list(self.shapes) or list(shapes or {})
        with zipfile.ZipFile(self.path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name in names:
                if name in self.shapes:
                    row_shape, dtype = self.shapes[name]
                else:  # nothing was ever stored: the signal with no rows
                    row_shape, dtype = np.shape(shapes[name])[1:], self._dtype(name)
                raw = self.partial / f"{name}.raw"
                _write_member(zf, name, dtype, (self.rows, *row_shape), _blocks(raw) if raw.exists() else [])
        shutil.rmtree(self.partial, ignore_errors=True)
        return self.path

    def signals(self, shapes: Mapping[str, np.ndarray] | None = None) -> NpzSignals:
        return NpzSignals(self.path)


def _blocks(path: Path) -> Iterator[bytes]:
    with open(path, "rb") as fh:
        while block := fh.read(_BLOCK):
            yield block
