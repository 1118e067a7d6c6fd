"""Reading pickles that came from someone else (mmdetection3d's info ``.pkl`` files) without running
their code.

``pickle.load`` calls whatever callable a file names: ``os.system`` as easily as numpy's array
reconstruction. :func:`load_pickle` unpickles with an allow-list: plain containers and numbers
(the pickle machine builds those itself), numpy's array and scalar reconstruction of numeric
dtypes, and ``_codecs.encode`` for the latin-1 bytes of protocol 2. Any other global is refused in
one line before it is looked up, so nothing it names is imported or called. The result holds only
dicts, lists, tuples, strings, bytes, numbers, booleans, ``None`` and numeric or fixed-width text arrays.
"""

from __future__ import annotations

import io
import os
import pickle
from typing import Any

import numpy as np

from model.errors import UserError
from model.files import read_regular

#: Most bytes an info file may hold (v1.0-trainval's train infos are about 400 MB).
MAX_PICKLE_BYTES = 2 * 2**30
#: Deepest nesting of containers a result may have (an info file needs 6).
MAX_DEPTH = 32
#: dtype kinds an array or scalar may have: booleans, integers, floats, complex numbers, and
#: fixed-width text and bytes (0.17 info files keep class names in such arrays).
NUMERIC_KINDS = "biufcUS"


def _dtype(*args):
    """``numpy.dtype`` of a numeric type only (an object dtype would hold arbitrary objects)."""
    dt = np.dtype(*args)
    if dt.kind not in NUMERIC_KINDS or dt.fields is not None:
        raise pickle.UnpicklingError(f"a numpy dtype {dt} (only numeric dtypes are read)")
    return dt


def _scalar(dtype, data=None):
    if not isinstance(dtype, np.dtype) or dtype.kind not in NUMERIC_KINDS or not isinstance(data, bytes):
        raise pickle.UnpicklingError("a numpy scalar that is not a number")
    return np.frombuffer(data, dtype, count=1)[0]


def _reconstruct(cls, shape, dtype):
    if cls is not np.ndarray:
        raise pickle.UnpicklingError("an array of a class other than numpy.ndarray")
    return np.ndarray.__new__(np.ndarray, shape, _dtype(dtype) if not isinstance(dtype, np.dtype) else dtype)


def _frombuffer(buf, dtype, shape, order):
    """Protocol 5's out-of-band array: numeric dtype, the bytes it names, the shape it says."""
    if not isinstance(dtype, np.dtype) or dtype.kind not in NUMERIC_KINDS or order not in ("C", "F"):
        raise pickle.UnpicklingError("a numpy buffer that is not a numeric array")
    return np.frombuffer(bytes(buf), dtype).reshape(shape, order=order).copy()


def _encode(text, encoding="utf-8"):
    """``_codecs.encode`` as protocol 2 uses it (bytes written as latin-1 text)."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError("a _codecs.encode call other than protocol 2's latin-1 bytes")
    return text.encode("latin-1")


#: (module, name) -> the callable the pickle gets instead. numpy 1 and numpy 2 spell the module
#: of its array helpers differently.
ALLOWED = {
    ("numpy", "dtype"): _dtype,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy.core.multiarray", "scalar"): _scalar,
    ("numpy._core.multiarray", "scalar"): _scalar,
    ("numpy.core.multiarray", "_reconstruct"): _reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _reconstruct,
    ("numpy.core.numeric", "_frombuffer"): _frombuffer,
    ("numpy._core.numeric", "_frombuffer"): _frombuffer,
    ("_codecs", "encode"): _encode,
}


class _AllowList(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        found = ALLOWED.get((module, name))
        if found is None:
            raise pickle.UnpicklingError(f"it names {module}.{name}, which is not on the allow-list")
        return found


def load_pickle(path: str | os.PathLike, max_bytes: int = MAX_PICKLE_BYTES) -> Any:
    """The contents of the pickle file ``path``, read with the allow-list; a one-line
    :class:`UserError` naming the file for anything else (another global, an object array, a
    damaged or truncated file, a special file)."""
    data = read_regular(path, max_bytes)
    try:
        value = _AllowList(io.BytesIO(data)).load()
    except pickle.UnpicklingError as e:
        raise UserError(f"{path}: refused: {_one_line(e)}") from None
    except (EOFError, ValueError, TypeError, KeyError, IndexError, AttributeError, OverflowError, MemoryError) as e:
        raise UserError(f"{path}: not a readable pickle ({type(e).__name__}: {_one_line(e)[:80]})") from None
    except RecursionError:
        raise UserError(f"{path}: not a readable pickle (nested too deep)") from None
    _check_tree(value, path)
    return value


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())


def _check_tree(value: Any, path) -> None:
    """Only plain data and numeric arrays, at most :data:`MAX_DEPTH` deep (iteratively)."""
    stack = [(value, 0)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, dict | list | tuple):
            if depth >= MAX_DEPTH:
                raise UserError(f"{path}: refused: containers nested deeper than {MAX_DEPTH} levels")
            items = [x for kv in v.items() for x in kv] if isinstance(v, dict) else list(v)
            stack.extend((x, depth + 1) for x in items)
        elif isinstance(v, np.ndarray):
            if v.dtype.kind not in NUMERIC_KINDS:
                raise UserError(f"{path}: refused: a numpy array of dtype {v.dtype} (only numeric arrays are read)")
        elif not isinstance(v, str | bytes | int | float | complex | bool | np.generic) and v is not None:
            raise UserError(f"{path}: refused: an object of type {type(v).__name__}")
