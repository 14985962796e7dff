"""Restricted unpicklers for motion files: plain pickles and joblib dumps, numpy arrays and builtins only.

A pickle can run arbitrary code through any global it names, so ``find_class`` maps an explicit
allow-list to checked factories of our own: builtin containers and scalars, plain numeric numpy
arrays and dtypes, and for joblib files ``joblib.numpy_pickle.NumpyArrayWrapper``, replaced by an
inert class. joblib writes each array's raw bytes straight after the wrapper's BUILD opcode
(outside the pickle frames), so the reader is the pure-Python unpickler with BUILD extended to read
them. BUILD never hands unchecked state to numpy (a malformed dtype state can crash it), and object,
string or record arrays (a nested, unrestricted pickle) are refused. joblib itself is never
imported. Protocols 0-5 are read.
"""

from __future__ import annotations

import builtins
import io
import pickle
from pathlib import Path

import numpy as np

MAX_ARRAY_BYTES = 1 << 30  # one array in a motion pickle; a larger header is corrupt or hostile
NUMERIC_KINDS = "?biufc"  # numpy dtype kinds a motion array may have (no objects, strings or records)


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle names a global outside the allow-list, or is malformed."""


def _refuse(module: str, name: str) -> UnsafePickleError:
    return UnsafePickleError(
        f"refusing to load {module}.{name}: motion pickles may hold only numpy arrays and builtins"
    )


def _numeric(dtype) -> np.dtype:
    if not isinstance(dtype, np.dtype) or dtype.kind not in NUMERIC_KINDS or dtype.fields or dtype.subdtype:
        raise UnsafePickleError(f"refusing numpy dtype {dtype!r}: motion arrays are plain numeric")
    return dtype


def _dtype(spec, align=False, copy=True) -> np.dtype:
    """numpy.dtype(spec) for plain numeric type codes only (object/record dtypes can crash numpy's
    ``__setstate__`` or hold nested pickles)."""
    if not isinstance(spec, str) or len(spec) > 4:
        raise UnsafePickleError(f"refusing numpy dtype spec {spec!r}")
    try:
        return _numeric(np.dtype(spec))
    except TypeError:
        raise UnsafePickleError(f"refusing numpy dtype spec {spec!r}") from None


def _reconstruct(cls, shape, typecode):
    if cls is not np.ndarray:
        raise UnsafePickleError(f"refusing array subclass {cls!r}")
    return np.ndarray.__new__(np.ndarray, (0,), np.uint8)


def _scalar(dtype, data: bytes):
    dtype = _numeric(dtype)
    if not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise UnsafePickleError("malformed numpy scalar")
    return np.frombuffer(data, dtype=dtype)[0]


def _array(data: bytes, dtype: np.dtype, shape: tuple[int, ...], fortran: bool) -> np.ndarray:
    """A writable copy of raw ``data`` as an array of ``shape`` (already checked), C or Fortran order."""
    array = np.frombuffer(data, dtype=dtype).copy()
    return array.reshape(shape[::-1]).transpose() if fortran else array.reshape(shape)


def _frombuffer(buf, dtype, shape, order):
    dtype = _numeric(dtype)
    data = bytes(buf)
    return _array(data, dtype, _checked_shape(shape, dtype, len(data)), order == "F")


def _checked_shape(shape, dtype: np.dtype, nbytes: int | None) -> tuple[int, ...]:
    if not isinstance(shape, tuple) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise UnsafePickleError(f"malformed array shape {shape!r}")
    want = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if want > MAX_ARRAY_BYTES:
        raise UnsafePickleError(f"array of {want} bytes exceeds the {MAX_ARRAY_BYTES}-byte cap")
    if nbytes is not None and nbytes != want:
        raise UnsafePickleError(f"array data has {nbytes} bytes, its shape {shape} needs {want}")
    return shape


def _encode(text, encoding="latin1"):  # protocol-2 pickles store ndarray bytes as latin-1 strings
    if not isinstance(text, str) or encoding != "latin1":
        raise UnsafePickleError("malformed _codecs.encode call")
    return text.encode("latin1")


_NUMPY = {"_reconstruct": _reconstruct, "scalar": _scalar, "_frombuffer": _frombuffer}
SAFE_GLOBALS: dict[tuple[str, str], object] = {
    **{(f"numpy.{core}.{mod}", name): fn for core in ("core", "_core") for mod in ("multiarray", "numeric")
       for name, fn in _NUMPY.items()},  # fmt: skip
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): _dtype,
    ("_codecs", "encode"): _encode,
    **{("builtins", n): getattr(builtins, n) for n in
       ("dict", "list", "tuple", "set", "frozenset", "int", "float", "str", "bytes", "bool", "bytearray")},
}  # fmt: skip
JOBLIB_WRAPPER = ("joblib.numpy_pickle", "NumpyArrayWrapper")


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
        dtype = _numeric(dtype)  # object arrays would hold a nested, unrestricted pickle
        if order not in ("C", "F"):
            raise UnsafePickleError(f"joblib array header has order {order!r}")
        shape = _checked_shape(shape, dtype, None)
        nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if self.__dict__.get("numpy_array_alignment_bytes") is not None:
            pad = read(1)
            if len(pad) != 1:
                raise UnsafePickleError("joblib file ends inside an array header")
            read(pad[0])
        data = read(nbytes)
        if len(data) != nbytes:
            raise UnsafePickleError(f"joblib file ends inside an array ({len(data)} of {nbytes} bytes)")
        return _array(data, dtype, shape, order == "F")


class SafeUnpickler(pickle._Unpickler):  # type: ignore[name-defined]  (pure Python: BUILD is hookable)
    """Rebuilds builtins and plain numeric numpy arrays (and joblib's array wrapper), nothing else.

    Every global resolves to one of the checked factories above; BUILD on a dtype applies only a byte
    order, BUILD on an array goes through a shape/dtype/size check first, so no state reaches numpy's
    own ``__setstate__`` unchecked."""

    dispatch = dict(pickle._Unpickler.dispatch)  # type: ignore[attr-defined]

    def find_class(self, module: str, name: str):
        """Resolve only allow-listed globals; anything else raises UnsafePickleError."""
        if (module, name) == JOBLIB_WRAPPER:
            return _ArrayWrapper
        if (module, name) not in SAFE_GLOBALS:
            raise _refuse(module, name)
        return SAFE_GLOBALS[(module, name)]

    def load_build(self) -> None:
        """BUILD opcode: rebuild numpy dtypes and arrays from raw bytes without calling ``__setstate__``."""
        state, inst = self.stack[-1], self.stack[-2]
        if isinstance(inst, np.dtype):
            self.stack.pop()
            if not isinstance(state, tuple) or len(state) < 2 or state[1] not in ("<", ">", "|", "="):
                raise UnsafePickleError(f"malformed numpy dtype state {state!r}")
            if state[1] in "<>":
                self.stack[-1] = inst.newbyteorder(state[1])
            return
        if isinstance(inst, np.ndarray):
            self.stack.pop()
            if not isinstance(state, tuple) or len(state) != 5:
                raise UnsafePickleError("malformed numpy array state")
            _, shape, dtype, fortran, data = state
            dtype = _numeric(dtype)
            if isinstance(data, bytearray):
                data = bytes(data)
            if not isinstance(data, bytes):
                raise UnsafePickleError("numpy array state holds no raw bytes (object arrays are refused)")
            self.stack[-1] = _array(data, dtype, _checked_shape(shape, dtype, len(data)), bool(fortran))
            return
        super().load_build()
        if isinstance(self.stack[-1], _ArrayWrapper):
            self.stack[-1] = self.stack[-1].read(self.read)

    dispatch[pickle.BUILD[0]] = load_build


def safe_load(path: Path, raw: bytes | None = None):
    """Unpickle ``path`` (plain pickle or joblib dump) with the allow-list; raise UnsafePickleError."""
    raw = path.read_bytes() if raw is None else raw
    try:
        return SafeUnpickler(io.BytesIO(raw)).load()
    except UnsafePickleError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, IndexError) as e:
        raise UnsafePickleError(f"not a readable pickle: {type(e).__name__}: {e}") from None
