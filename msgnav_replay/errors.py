"""The error of a dataset that names the file and the place in it, importable before anything heavy (no
numpy): ``eval`` answers a missing dataset folder with it before its imports."""

from __future__ import annotations

from pathlib import Path


def row_word(file: str | Path) -> str:
    """How a record's position in ``file`` is named: 'line' (1-based) in a JSON-lines file, else 'row'
    (0-based)."""
    return "line" if str(file).endswith(".jsonl") else "row"


class DatasetError(ValueError):
    """A problem in a dataset, located by file, row and field.

    ``row`` is where the record sits in its file, numbered as the tools that open such a file number it:
    the 0-based row of a parquet table (as pyarrow and pandas index rows, and as frame and station ids
    count), the 1-based line of a JSON-lines file (as editors, ``grep -n`` and the json module number
    lines; shown as ``line N``)."""

    def __init__(self, file: str | Path, message: str, *, row: int | None = None, field: str | None = None):
        self.file = str(file)
        self.row = row
        self.field = field
        self.message = message
        super().__init__(self.describe())

    def __reduce__(self):
        """Pickled by its attributes (an error raised in a worker process reaches the driver whole)."""
        return _rebuilt_error, (type(self), self.__dict__)

    def describe(self) -> str:
        """``file[ row N | line N][ field F]: message`` — one line, no traceback."""
        where = self.file
        if self.row is not None:
            where += f" {row_word(self.file)} {self.row}"
        if self.field is not None:
            where += f" field '{self.field}'"
        return f"{where}: {self.message}"


def _rebuilt_error(kind: type[DatasetError], attributes: dict) -> DatasetError:
    """A :class:`DatasetError` (or subclass) with ``attributes``, as pickled by ``__reduce__``."""
    error = kind.__new__(kind)
    error.__dict__.update(attributes)
    Exception.__init__(error, error.describe())
    return error


def check_dataset_folder(root: str | Path) -> None:
    """Raise :class:`DatasetError` ("dataset folder not found") unless ``root`` is a folder."""
    if not Path(root).is_dir():
        raise DatasetError(root, "dataset folder not found")
