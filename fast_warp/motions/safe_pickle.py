"""Restricted unpicklers for motion files: plain pickles and joblib dumps, numpy arrays and builtins only.

A pickle can run arbitrary code through any global it names, so ``find_class`` admits an explicit
allow-list: builtin containers and scalars, numpy's array reconstruction and dtypes, and for joblib
files ``joblib.numpy_pickle.NumpyArrayWrapper``, which is replaced by our own inert class. joblib
writes each array's raw bytes straight after the wrapper's BUILD opcode (outside the pickle frames),
so the joblib reader is the pure-Python unpickler with that one opcode extended to read them; object
arrays (whose payload would be a nested, unrestricted pickle) are refused. joblib itself is never
imported. Protocols 0-5 are read.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np

_NUMPY_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),  # protocol-5 pickles of arrays
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("_codecs", "encode"),  # protocol-2 pickles store ndarray bytes as latin-1 strings
}
_BUILTINS = ("dict", "list", "tuple", "set", "frozenset", "int", "float", "str", "bytes", "bool", "bytearray")
SAFE_GLOBALS = _NUMPY_GLOBALS | {("builtins", n) for n in _BUILTINS}
JOBLIB_WRAPPER = ("joblib.numpy_pickle", "NumpyArrayWrapper")
MAX_ARRAY_BYTES = 1 << 30  # one array in a motion pickle; a larger header is corrupt or hostile


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle names a global outside the allow-list, or is malformed."""


def _refuse(module: str, name: str) -> UnsafePickleError:
    return UnsafePickleError(
        f"refusing to load {module}.{name}: motion pickles may hold only numpy arrays and builtins"
    )


class RestrictedUnpickler(pickle.Unpickler):
    """C unpickler that can rebuild numpy arrays and builtin containers and nothing else."""

    def find_class(self, module: str, name: str):
        if (module, name) not in SAFE_GLOBALS:
            raise _refuse(module, name)
        return super().find_class(module, name)


class _ArrayWrapper:
    """Inert stand-in for joblib's NumpyArrayWrapper: holds the header joblib pickled."""

    def __setstate__(self, state: dict) -> None:
        if not isinstance(state, dict):
            raise UnsafePickleError("joblib array header is not a dict")
        self.__dict__.update(state)

    def read(self, read) -> np.ndarray:
        dtype = self.__dict__.get("dtype")
        shape = self.__dict__.get("shape")
        order = self.__dict__.get("order", "C")
        if not isinstance(dtype, np.dtype) or not isinstance(shape, tuple):
            raise UnsafePickleError("joblib array header lacks a numpy dtype and a shape tuple")
        if dtype.hasobject:
            raise UnsafePickleError("joblib object arrays hold a nested pickle and are refused")
        if not all(isinstance(s, int) and s >= 0 for s in shape) or order not in ("C", "F"):
            raise UnsafePickleError(f"joblib array header has shape {shape!r}, order {order!r}")
        count = int(np.prod(shape, dtype=np.int64))
        nbytes = count * dtype.itemsize
        if nbytes > MAX_ARRAY_BYTES:
            raise UnsafePickleError(f"joblib array of {nbytes} bytes exceeds the {MAX_ARRAY_BYTES}-byte cap")
        if self.__dict__.get("numpy_array_alignment_bytes") is not None:
            pad = read(1)
            if len(pad) != 1:
                raise UnsafePickleError("joblib file ends inside an array header")
            read(pad[0])
        data = read(nbytes)
        if len(data) != nbytes:
            raise UnsafePickleError(f"joblib file ends inside an array ({len(data)} of {nbytes} bytes)")
        array = np.frombuffer(data, dtype=dtype).copy()
        if order == "F":
            return array.reshape(shape[::-1]).transpose()
        return array.reshape(shape)


class JoblibUnpickler(pickle._Unpickler):  # type: ignore[name-defined]  (the pure-Python unpickler)
    """Reads ``joblib.dump`` files: the allow-list above plus joblib's array wrapper."""

    dispatch = dict(pickle._Unpickler.dispatch)  # type: ignore[attr-defined]

    def find_class(self, module: str, name: str):
        if (module, name) == JOBLIB_WRAPPER:
            return _ArrayWrapper
        if (module, name) not in SAFE_GLOBALS:
            raise _refuse(module, name)
        return super().find_class(module, name)

    def load_build(self) -> None:
        super().load_build()
        if isinstance(self.stack[-1], _ArrayWrapper):
            self.stack[-1] = self.stack[-1].read(self.read)

    dispatch[pickle.BUILD[0]] = load_build


def is_joblib(raw: bytes) -> bool:
    """joblib dumps name their array wrapper class near the start of the stream."""
    return b"NumpyArrayWrapper" in raw[:4096] and b"joblib.numpy_pickle" in raw[:4096]


def safe_load(path: Path, raw: bytes | None = None):
    """Unpickle ``path`` (plain pickle or joblib dump) with the allow-list; raise UnsafePickleError."""
    raw = path.read_bytes() if raw is None else raw
    reader = JoblibUnpickler if is_joblib(raw) else RestrictedUnpickler
    try:
        return reader(io.BytesIO(raw)).load()
    except UnsafePickleError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, IndexError) as e:
        raise UnsafePickleError(f"not a readable pickle: {type(e).__name__}: {e}") from None
