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
import math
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
#: What a damaged pickle raises while it is read (numpy's own errors included).
UNREADABLE = (
    EOFError,
    ValueError,
    TypeError,
    KeyError,
    IndexError,
    AttributeError,
    OverflowError,
    MemoryError,
    RuntimeError,
)


class _Dtype:
    """A numpy dtype the pickle makes (``numpy.dtype(*args)``, numeric only), whose state the
    pickle then sets (its BUILD). numpy's own ``__setstate__`` takes any flags and sizes, and a
    dtype whose flags say it holds object references makes numpy read an array's bytes as
    pointers: here the state is accepted only where it is the dtype's own, and the dtype is used
    as numpy made it."""

    def __init__(self, dtype: np.dtype):
        self.dtype = dtype

    def __setstate__(self, state) -> None:
        if state != self.dtype.__reduce__()[2]:
            raise pickle.UnpicklingError(f"a numpy dtype {self.dtype} whose pickled state is not its own")


class _Array:
    """An array the pickle makes (numpy's ``_reconstruct``) and fills (its BUILD: version, shape,
    dtype, Fortran order, bytes), made here with ``numpy.frombuffer`` from the checked parts, never
    by numpy's own ``__setstate__``."""

    def __init__(self):
        self.array: np.ndarray | None = None

    def __setstate__(self, state) -> None:
        if not (isinstance(state, tuple) and len(state) == 5 and state[0] == 1):
            raise pickle.UnpicklingError("a numpy array state of an unknown form")
        _, shape, dtype, fortran, data = state
        dtype = _numeric(dtype)
        if not (isinstance(shape, tuple) and all(type(n) is int and n >= 0 for n in shape)):
            raise pickle.UnpicklingError(f"a numpy array of shape {shape!r}")
        if not isinstance(fortran, bool) or not isinstance(data, bytes):
            raise pickle.UnpicklingError("a numpy array whose data are not bytes")
        if math.prod(shape) * dtype.itemsize != len(data):
            raise pickle.UnpicklingError(f"a numpy array of shape {shape} with {len(data)} bytes of {dtype}")
        self.array = np.frombuffer(data, dtype).reshape(shape, order="F" if fortran else "C").copy()


class _Marker:
    """What the pickle gets for ``numpy.ndarray``: only :func:`_reconstruct` takes it (calling it fails)."""


_NDARRAY = _Marker()


def _dtype(*args) -> _Dtype:
    """``numpy.dtype`` of a numeric type only (an object dtype would hold arbitrary objects)."""
    dt = np.dtype(*args)
    if dt.kind not in NUMERIC_KINDS or dt.fields is not None or dt.subdtype is not None:
        raise pickle.UnpicklingError(f"a numpy dtype {dt} (only numeric dtypes are read)")
    return _Dtype(dt)


def _numeric(dtype) -> np.dtype:
    """The numpy dtype a :class:`_Dtype` of the pickle holds; anything else is refused."""
    if not isinstance(dtype, _Dtype):
        raise pickle.UnpicklingError("a numpy value without a numeric dtype")
    return dtype.dtype


def _scalar(dtype, data=None):
    dtype = _numeric(dtype)
    if not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise pickle.UnpicklingError("a numpy scalar that is not a number")
    return np.frombuffer(data, dtype, count=1)[0]


def _reconstruct(cls, shape, typecode) -> _Array:
    if cls is not _NDARRAY:
        raise pickle.UnpicklingError("an array of a class other than numpy.ndarray")
    return _Array()  # its shape, dtype and data come with its state


def _frombuffer(buf, dtype, shape, order):
    """Protocol 5's out-of-band array: numeric dtype, the bytes it names, the shape it says."""
    dtype = _numeric(dtype)
    if order not in ("C", "F") or not isinstance(shape, tuple) or not all(type(n) is int and n >= 0 for n in shape):
        raise pickle.UnpicklingError("a numpy buffer that is not a numeric array")
    data = bytes(buf)
    if math.prod(shape) * dtype.itemsize != len(data):
        raise pickle.UnpicklingError(f"a numpy buffer of shape {shape} with {len(data)} bytes of {dtype}")
    return np.frombuffer(data, dtype).reshape(shape, order=order).copy()


def _encode(text, encoding="utf-8"):
    """``_codecs.encode`` as protocol 2 uses it (bytes written as latin-1 text)."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError("a _codecs.encode call other than protocol 2's latin-1 bytes")
    return text.encode("latin-1")


#: (module, name) -> the callable the pickle gets instead. numpy 1 and numpy 2 spell the module
#: of its array helpers differently.
ALLOWED = {
    ("numpy", "dtype"): _dtype,
    ("numpy", "ndarray"): _NDARRAY,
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
    except RecursionError:
        raise UserError(f"{path}: not a readable pickle (nested too deep)") from None
    except UNREADABLE as e:
        raise UserError(f"{path}: not a readable pickle ({type(e).__name__}: {_one_line(e)[:80]})") from None
    return _plain(value, path)


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())


def _plain(value: Any, path) -> Any:
    """``value`` with the arrays and dtypes the pickle made (:class:`_Array`, :class:`_Dtype`) in
    place of their stand-ins; only plain data and numeric arrays, at most :data:`MAX_DEPTH` deep.
    Each object is looked at once (a file may share one object many times)."""
    done: dict[int, Any] = {}

    def walk(v, depth: int):
        if id(v) in done:
            return done[id(v)]
        if isinstance(v, dict | list | tuple) and depth >= MAX_DEPTH:
            raise UserError(f"{path}: refused: containers nested deeper than {MAX_DEPTH} levels")
        if isinstance(v, list):
            done[id(v)] = v
            v[:] = [walk(x, depth + 1) for x in v]
        elif isinstance(v, dict):
            done[id(v)] = v
            items = [(walk(k, depth + 1), walk(x, depth + 1)) for k, x in v.items()]
            v.clear()
            v.update(items)
        elif isinstance(v, tuple):
            done[id(v)] = tuple(walk(x, depth + 1) for x in v)
        elif isinstance(v, _Array):
            if v.array is None:
                raise UserError(f"{path}: refused: a numpy array without its data")
            done[id(v)] = v.array
        elif isinstance(v, _Dtype):
            done[id(v)] = v.dtype
        elif isinstance(v, np.ndarray):  # protocol 5's buffers
            if v.dtype.kind not in NUMERIC_KINDS:
                raise UserError(f"{path}: refused: a numpy array of dtype {v.dtype} (only numeric arrays are read)")
            done[id(v)] = v
        elif isinstance(v, str | bytes | int | float | complex | bool | np.generic) or v is None:
            done[id(v)] = v
        else:
            raise UserError(f"{path}: refused: an object of type {type(v).__name__}")
        return done[id(v)]

    return walk(value, 0)
