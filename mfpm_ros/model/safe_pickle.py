"""A restricted unpickler for SMPL-family model files (`.pkl`).

The official SMPL, SMPL+H and SMPL-X `.pkl` files are Python 2 pickles (read with
``encoding="latin1"``) holding a dict of numpy arrays, scipy sparse matrices (``J_regressor``),
chumpy ``Ch`` arrays (``v_template``, ``shapedirs``, ``weights`` ...) and a few plain values.
``pickle.load`` on such a file runs whatever callables the file names, so a file from the
internet could run any code. This module reads them without importing chumpy and without ever
calling anything the file chooses:

* every global a pickle names is looked up in a fixed table (``_ALLOWED_GLOBALS``); anything else
  (``os.system``, ``subprocess.Popen``, ``builtins.eval`` / ``getattr`` / ``__import__`` ...) is
  refused with :class:`UnsafePickleError` naming the file and the global, before it is imported;
* the opcodes that call things (REDUCE, NEWOBJ, BUILD) are re-implemented here and only act on
  objects from that table, so a pickle cannot call an admitted *class* as a function, call a
  method it dug out of an object, or set attributes on a class;
* chumpy arrays and scipy sparse matrices are never instantiated from the pickle: stand-in
  records keep their pickled state, and after loading they are turned into a plain
  ``numpy.ndarray`` (the ``Ch``'s ``x``) or a ``scipy.sparse`` matrix built through scipy's own
  validating constructor.

The pure-Python unpickler (``pickle._Unpickler``) is used because its opcode handlers can be
replaced one by one; the C unpickler only lets ``find_class`` be overridden. These files hold a
few hundred opcodes (the arrays are single byte strings), so the speed difference is
irrelevant.
"""
from __future__ import annotations

import io
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy._core import multiarray as _np_multiarray
from numpy._core import numeric as _np_numeric

__all__ = ["ModelFileError", "UnsafePickleError", "safe_load_pickle", "safe_loads"]


class ModelFileError(ValueError):
    """A body-model file cannot be used; the message names the file and what is wrong.

    Defined here (the lowest layer) and re-exported by :mod:`mfpm_ros.model.body_model`.
    """


class UnsafePickleError(ModelFileError):
    """The pickle asks for something a model file never contains (a global, a call or an
    attribute write outside the admitted set). Nothing it asked for was run."""


# --- stand-ins: records of pickled state, turned into plain data after loading -------------

class _StandInMeta(type):
    """Metaclass that freezes the stand-in classes: a pickle may BUILD/setattr only on the
    instances we create, never rewrite the class (e.g. plant a ``__setstate__``)."""

    def __setattr__(cls, name, value):
        raise UnsafePickleError(f"attempt to set attribute {name!r} on class {cls.__name__}")

    def __delattr__(cls, name):
        raise UnsafePickleError(f"attempt to delete attribute {name!r} on class {cls.__name__}")


class _PickledState(metaclass=_StandInMeta):
    """Holds the state dict a pickle BUILDs into an object of an admitted foreign class."""

    __slots__ = ("state",)
    source = ""  # the global the pickle named, for messages

    def __init__(self) -> None:
        object.__setattr__(self, "state", {})


class _ChumpyArray(_PickledState):
    """Stand-in for ``chumpy.ch.Ch``: a plain chumpy array pickles as its ``__dict__``
    (minus weak-reference caches), whose ``x`` entry is the ndarray value."""

    __slots__ = ()
    source = "chumpy.ch.Ch"


class _CscMatrix(_PickledState):
    """Stand-in for ``scipy.sparse.csc_matrix`` (state: data, indices, indptr, _shape)."""

    __slots__ = ()
    source = "scipy.sparse.csc_matrix"
    sparse_format = "csc"


class _CsrMatrix(_PickledState):
    """Stand-in for ``scipy.sparse.csr_matrix``."""

    __slots__ = ()
    source = "scipy.sparse.csr_matrix"
    sparse_format = "csr"


_STAND_INS = (_ChumpyArray, _CscMatrix, _CsrMatrix)


# --- the admitted callables; each checks its arguments so it cannot be abused --------------

def _reconstruct_ndarray(subtype, shape, typecode):
    """``numpy.core.multiarray._reconstruct``: creates an empty ndarray that BUILD then fills.
    Only the base ndarray class is allowed (a subclass would run its ``__array_finalize__``)."""
    if subtype is not np.ndarray:
        raise UnsafePickleError(f"_reconstruct of {subtype!r} (only numpy.ndarray)")
    return _np_multiarray._reconstruct(np.ndarray, shape, _make_dtype(typecode))


def _checked_dtype_spec(spec):
    if isinstance(spec, bytes):
        spec = spec.decode("latin1")
    if isinstance(spec, np.dtype):
        return spec
    if not isinstance(spec, str):
        raise UnsafePickleError(f"dtype spec of type {type(spec).__name__} (only a type string)")
    return spec


def _make_dtype(spec, align=False, copy=False):
    """``numpy.dtype(spec, align, copy)`` for a type string such as ``'f8'`` or ``'<i4'``.
    Object dtypes are refused: model files hold numbers and text, and an object array's
    payload would be whatever the pickle builds."""
    dtype = np.dtype(_checked_dtype_spec(spec), align=bool(align), copy=bool(copy))
    if dtype.hasobject:
        raise UnsafePickleError(f"numpy object dtype {spec!r} (model arrays hold numbers)")
    return dtype


def _make_scalar(dtype, data=None):
    """``numpy.core.multiarray.scalar``: a numpy scalar from its dtype and raw bytes."""
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise UnsafePickleError(f"numpy scalar of dtype {dtype!r} (only plain numeric dtypes)")
    if isinstance(data, str):
        data = data.encode("latin1")
    if not isinstance(data, bytes):
        raise UnsafePickleError("numpy scalar without raw bytes")
    return _np_multiarray.scalar(dtype, data)


def _frombuffer(buf, dtype, shape, order):
    """``numpy.core.numeric._frombuffer`` (protocol-5 style array pickles)."""
    if not isinstance(dtype, np.dtype) or dtype.hasobject:
        raise UnsafePickleError(f"array from buffer of dtype {dtype!r}")
    if isinstance(buf, str):
        buf = buf.encode("latin1")
    if not isinstance(buf, (bytes, bytearray)):
        raise UnsafePickleError("array from a buffer that is not bytes")
    return _np_numeric._frombuffer(bytes(buf), dtype, tuple(shape), str(order))


def _codecs_encode(text, encoding):
    """``_codecs.encode(str, 'latin1')``: how Python 3 pickles ``bytes`` at protocol < 3."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise UnsafePickleError(f"_codecs.encode with encoding {encoding!r} (only latin1)")
    return text.encode("latin1")


def _make_bytes(*args):
    """``bytes()``: how Python 3 pickles an empty ``bytes`` at protocol < 3 (an empty array's
    data). Only the empty call is admitted."""
    if args:
        raise UnsafePickleError("bytes(...) with arguments (only bytes() is admitted)")
    return b""


def _copyreg_reconstructor(cls, base, state):
    """``copy_reg._reconstructor(cls, object, None)``: how protocols 0 and 1 create plain
    objects. Admitted only for the stand-in classes on base ``object``."""
    if cls not in _STAND_INS or base is not object or state is not None:
        raise UnsafePickleError(f"copy_reg._reconstructor({cls!r}, {base!r}, ...)")
    return cls()


def _make_set(items=()):
    return set(_checked_hashables(items))


def _make_frozenset(items=()):
    return frozenset(_checked_hashables(items))


def _checked_hashables(items):
    if not isinstance(items, (list, tuple, set, frozenset)):
        raise UnsafePickleError(f"set from {type(items).__name__} (only a list or tuple)")
    return items


# (module, name) as written in the file -> the object it stands for. Python 2 module names
# (numpy.core, copy_reg, __builtin__) and their Python 3 names are both listed.
_ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {}
for _module in ("numpy.core.multiarray", "numpy._core.multiarray"):
    _ALLOWED_GLOBALS[(_module, "_reconstruct")] = _reconstruct_ndarray
    _ALLOWED_GLOBALS[(_module, "scalar")] = _make_scalar
for _module in ("numpy.core.numeric", "numpy._core.numeric"):
    _ALLOWED_GLOBALS[(_module, "_frombuffer")] = _frombuffer
_ALLOWED_GLOBALS[("numpy", "ndarray")] = np.ndarray  # only ever an argument to _reconstruct
_ALLOWED_GLOBALS[("numpy", "dtype")] = _make_dtype
_ALLOWED_GLOBALS[("chumpy.ch", "Ch")] = _ChumpyArray
for _module in ("scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse"):
    _ALLOWED_GLOBALS[(_module, "csc_matrix")] = _CscMatrix
for _module in ("scipy.sparse.csr", "scipy.sparse._csr", "scipy.sparse"):
    _ALLOWED_GLOBALS[(_module, "csr_matrix")] = _CsrMatrix
for _module in ("copy_reg", "copyreg"):
    _ALLOWED_GLOBALS[(_module, "_reconstructor")] = _copyreg_reconstructor
for _module in ("__builtin__", "builtins"):
    # data-only constructors a chumpy array's state uses (its `_dirty_vars` is a set), and
    # `object`, which is only ever the base argument of copy_reg._reconstructor
    _ALLOWED_GLOBALS[(_module, "set")] = _make_set
    _ALLOWED_GLOBALS[(_module, "frozenset")] = _make_frozenset
    _ALLOWED_GLOBALS[(_module, "object")] = object
    _ALLOWED_GLOBALS[(_module, "bytes")] = _make_bytes
_ALLOWED_GLOBALS[("_codecs", "encode")] = _codecs_encode

# What REDUCE may call, by identity.
_CALLABLE = frozenset(id(f) for f in (
    _reconstruct_ndarray, _make_scalar, _frombuffer, _make_dtype, _codecs_encode,
    _copyreg_reconstructor, _make_set, _make_frozenset, _make_bytes))


class _RestrictedUnpickler(pickle._Unpickler):  # noqa: SLF001 - the pure-Python one, on purpose
    dispatch = dict(pickle._Unpickler.dispatch)  # noqa: SLF001

    def find_class(self, module: str, name: str):
        try:
            return _ALLOWED_GLOBALS[(module, name)]
        except (KeyError, TypeError):
            raise UnsafePickleError(f"refused global {module}.{name}") from None

    def _load_reduce(self):
        args = self.stack.pop()
        func = self.stack[-1]
        if id(func) not in _CALLABLE:
            raise UnsafePickleError(f"refused call of {_describe(func)}")
        if not isinstance(args, tuple):
            raise UnsafePickleError("call arguments are not a tuple")
        self.stack[-1] = func(*args)

    def _load_newobj(self):
        self.stack.pop()  # the args: the stand-ins are created empty, BUILD supplies the state
        cls = self.stack.pop()
        if cls not in _STAND_INS:
            raise UnsafePickleError(f"refused object creation of {_describe(cls)}")
        self.append(cls())

    def _load_newobj_ex(self):
        self.stack.pop()  # kwargs
        self._load_newobj()

    def _load_build(self):
        state = self.stack.pop()
        inst = self.stack[-1]
        if isinstance(inst, _PickledState):
            if isinstance(state, tuple) and len(state) == 2:  # (dict state, slot state)
                state = {**(state[0] or {}), **(state[1] or {})}
            if not isinstance(state, dict):
                raise UnsafePickleError(f"state of {inst.source} is not a dict")
            inst.state.update(state)
        elif type(inst) is np.ndarray or isinstance(inst, np.dtype):
            if type(inst) is np.ndarray and _state_dtype_has_object(state):
                raise UnsafePickleError("numpy object array (model arrays hold numbers)")
            inst.__setstate__(state)  # numpy's C code: copies raw data / dtype fields
        else:
            raise UnsafePickleError(f"refused state update of {_describe(inst)}")

    def _refuse(self):
        raise UnsafePickleError("refused opcode (persistent id or old-style instance)")

    dispatch[pickle.REDUCE[0]] = _load_reduce
    dispatch[pickle.NEWOBJ[0]] = _load_newobj
    dispatch[pickle.NEWOBJ_EX[0]] = _load_newobj_ex
    dispatch[pickle.BUILD[0]] = _load_build
    dispatch[pickle.INST[0]] = _refuse
    dispatch[pickle.OBJ[0]] = _refuse
    dispatch[pickle.PERSID[0]] = _refuse
    dispatch[pickle.BINPERSID[0]] = _refuse


def _state_dtype_has_object(state) -> bool:
    """An ndarray state is (version, shape, dtype, is_fortran, data) or without version."""
    if not isinstance(state, tuple):
        return True
    dtypes = [part for part in state if isinstance(part, np.dtype)]
    return len(dtypes) != 1 or dtypes[0].hasobject


def _describe(obj) -> str:
    if isinstance(obj, type):
        return f"{obj.__module__}.{obj.__qualname__}"
    name = getattr(obj, "__qualname__", None)
    if isinstance(name, str):
        return f"{getattr(obj, '__module__', '?')}.{name}"
    return f"an object of type {type(obj).__name__}"


# --- after loading: stand-ins -> plain data ------------------------------------------------

def _to_plain(obj, memo: dict[int, Any]):
    """Replace stand-ins inside dicts/lists/tuples by numpy arrays / scipy matrices."""
    key = id(obj)
    if key in memo:
        return memo[key]
    if isinstance(obj, _ChumpyArray):
        if "x" not in obj.state:
            raise ModelFileError("a chumpy object has no 'x' array (a chumpy expression, not "
                                 "a plain array; re-save the model with plain arrays)")
        value = obj.state["x"]
        value = value if isinstance(value, np.ndarray) else np.asarray(value)
        if value.dtype.hasobject:
            raise ModelFileError("a chumpy array holds Python objects, not numbers")
        out = value
    elif isinstance(obj, (_CscMatrix, _CsrMatrix)):
        out = _sparse_from_state(obj)
    elif isinstance(obj, dict):
        out = {}
        memo[key] = out
        for k, v in obj.items():
            out[k] = _to_plain(v, memo)
        return out
    elif isinstance(obj, list):
        out = []
        memo[key] = out
        out.extend(_to_plain(v, memo) for v in obj)
        return out
    elif isinstance(obj, tuple):
        out = tuple(_to_plain(v, memo) for v in obj)
    else:
        out = obj
    memo[key] = out
    return out


def _sparse_from_state(obj: _PickledState):
    import scipy.sparse as sp

    state = obj.state
    shape = state.get("_shape", state.get("shape"))
    parts = [state.get(k) for k in ("data", "indices", "indptr")]
    if shape is None or any(not isinstance(p, np.ndarray) for p in parts):
        raise ModelFileError(f"a {obj.source} lacks data/indices/indptr arrays or its shape")
    if any(p.dtype.hasobject for p in parts):
        raise ModelFileError(f"a {obj.source} holds Python objects, not numbers")
    make = sp.csc_matrix if obj.sparse_format == "csc" else sp.csr_matrix
    try:
        # scipy's constructor checks index ranges and lengths against the shape
        return make(tuple(parts), shape=tuple(int(s) for s in shape))
    except Exception as exc:  # noqa: BLE001 - any inconsistency is a bad file
        raise ModelFileError(f"an invalid {obj.source}: {exc}") from None


# --- public entry points -------------------------------------------------------------------

def safe_loads(data: bytes, *, source: str = "<bytes>") -> Any:
    """Unpickle ``data`` with the restrictions above; errors name ``source``."""
    try:
        raw = _RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
        return _to_plain(raw, {})
    except UnsafePickleError as exc:
        raise UnsafePickleError(f"{source}: unsafe pickle, not loaded: {exc}") from None
    except ModelFileError as exc:
        raise ModelFileError(f"{source}: {exc}") from None
    except EOFError:
        raise ModelFileError(f"{source}: truncated pickle (ran out of data)") from None
    except RecursionError:
        raise ModelFileError(f"{source}: pickle nested too deeply") from None
    except MemoryError:
        raise ModelFileError(f"{source}: pickle asks for more memory than is available") from None
    except Exception as exc:  # noqa: BLE001 - whatever a cut or damaged stream triggers
        raise ModelFileError(f"{source}: truncated or corrupt pickle "
                             f"({type(exc).__name__}: {exc})") from None


def safe_load_pickle(path: str | os.PathLike) -> dict:
    """Read a SMPL-family ``.pkl`` file into a dict of plain values (numpy arrays, scipy
    sparse matrices, numbers, strings). Raises :class:`UnsafePickleError` (a
    :class:`ModelFileError`) for anything outside what these files contain, and
    :class:`ModelFileError` for unreadable, empty, truncated or non-dict files."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not data:
        raise ModelFileError(f"{path}: file is empty (0 bytes)")
    result = safe_loads(data, source=str(path))
    if not isinstance(result, dict):
        raise ModelFileError(f"{path}: pickle holds a {type(result).__name__}, not a dict of "
                             "model arrays")
    return result
