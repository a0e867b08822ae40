"""A restricted unpickler for the ecosystem's ``.pkl`` files (``templates.pkl``, VOCASET's
``subj_seq_to_idx.pkl``): numpy arrays, dicts, lists, tuples, strings and numbers only.

``pickle.load`` on a stranger's file runs whatever code the file names; this one resolves no
global except numpy's array-reconstruction helpers, so a malicious pickle fails before anything
in it runs.

``load_model_pickle`` admits, besides, the two classes a model file of the SMPL family (FLAME's
``generic_model.pkl``) holds, as inert stand-ins that run none of their code: chumpy's ``Ch``
(``ChumpyArray``: its array) and scipy's compressed sparse matrices (``SparseMatrix``: its three
arrays and shape). Neither chumpy nor scipy is imported.
"""

from __future__ import annotations

import io
import pickle

import numpy as np

from fxh_data.errors import InputError

_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("collections", "OrderedDict"),
    ("_codecs", "encode"),  # how protocol-2 pickles store bytes: str → bytes, nothing else
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "bytearray"),
    ("__builtin__", "set"),  # Python 2 era pickles
}


_ERRORS = (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError, IndexError, KeyError)


class ChumpyArray:
    """What a pickled ``chumpy.ch.Ch`` holds, without chumpy. Ch defines no ``__reduce__``; its
    ``__getstate__`` (chumpy/ch.py) is its ``__dict__`` less ``_parents`` and ``_cache``, the array
    under ``x`` (set by ``Ch.__new__``), the rest bookkeeping (``_dirty_vars``, ``_itr``,
    ``_make_dense``, ``_make_sparse``, ``_depends_on_deps``). So a protocol-2 pickle is NEWOBJ of
    ``chumpy.ch.Ch`` with no arguments then BUILD of that dict; protocols 0 and 1 reach the same
    through ``copy_reg._reconstructor(Ch, object, None)``. ``x``: the ndarray, as pickled."""

    __slots__ = ("x",)

    def __setstate__(self, state) -> None:
        if not isinstance(state, dict) or not isinstance(state.get("x"), np.ndarray):
            raise pickle.UnpicklingError("a chumpy Ch whose state holds no array 'x'")
        self.x = state["x"]


class SparseMatrix:
    """What a pickled ``scipy.sparse`` ``csc_matrix``/``csr_matrix`` holds, without scipy: no
    ``__reduce__`` either, so NEWOBJ of the class then BUILD of its ``__dict__`` — ``_shape``
    (``shape`` in old scipy), ``data``, ``indices``, ``indptr`` (and ``maxprint``, ignored).
    ``dense`` checks the structure against the shape and makes the array."""

    __slots__ = ("shape", "data", "indices", "indptr")
    compressed_rows: bool  # csr (True) or csc (False), the subclass's

    def __setstate__(self, state) -> None:
        shape = state.get("_shape", state.get("shape")) if isinstance(state, dict) else None
        arrays = [state.get(k) if isinstance(state, dict) else None for k in ("data", "indices", "indptr")]
        if (not isinstance(shape, tuple) or len(shape) != 2 or not all(isinstance(n, int) and n >= 0 for n in shape)
                or not all(isinstance(a, np.ndarray) and a.ndim == 1 for a in arrays)):
            raise pickle.UnpicklingError("a scipy sparse matrix without its shape, data, indices and indptr")
        self.shape = shape
        self.data, self.indices, self.indptr = arrays

    def dense(self, source: str, what: str) -> np.ndarray:
        """The (rows, columns) float64 array; InputError naming ``source`` and ``what`` for
        indices that do not fit the shape. The caller checks ``shape`` first: the array is as
        large as the shape says, which the bytes read do not bound."""
        rows, cols = self.shape
        outer, inner = (rows, cols) if self.compressed_rows else (cols, rows)
        ptr, idx = self.indptr, self.indices
        ok = (ptr.dtype.kind in "iu" and idx.dtype.kind in "iu" and self.data.dtype.kind in "fiu"
              and len(ptr) == outer + 1 and len(idx) == len(self.data) and ptr[0] == 0 and ptr[-1] == len(idx)
              and bool(np.all(np.diff(ptr.astype(np.int64)) >= 0))
              and (len(idx) == 0 or (int(idx.min()) >= 0 and int(idx.max()) < inner)))
        if not ok:
            raise InputError(source, f"{what}: a sparse matrix whose indices do not fit its shape {list(self.shape)}",
                             "unreadable")
        out = np.zeros((outer, inner))
        lines = np.repeat(np.arange(outer), np.diff(ptr.astype(np.int64)))
        np.add.at(out, (lines, idx.astype(np.int64)), self.data.astype(np.float64))
        return out if self.compressed_rows else out.T.copy()


class _Csc(SparseMatrix):
    __slots__ = ()
    compressed_rows = False


class _Csr(SparseMatrix):
    __slots__ = ()
    compressed_rows = True


def _reconstructor(cls, base, state):
    """``copy_reg._reconstructor`` as protocols 0 and 1 use it for a plain class: only for the
    stand-ins, over ``object``, without state (BUILD gives it)."""
    if cls not in _STAND_INS or base is not object or state is not None:
        raise pickle.UnpicklingError("refused copy_reg._reconstructor of anything but chumpy or scipy arrays")
    return object.__new__(cls)


_STAND_INS = (ChumpyArray, _Csc, _Csr)
_MODEL_GLOBALS = {
    ("chumpy.ch", "Ch"): ChumpyArray,
    **{(f"scipy.sparse.{p}{f}", f"{f}_matrix"): c for f, c in (("csc", _Csc), ("csr", _Csr)) for p in ("", "_")},
    ("copy_reg", "_reconstructor"): _reconstructor, ("copyreg", "_reconstructor"): _reconstructor,
    ("__builtin__", "object"): object, ("builtins", "object"): object,
}


class _Restricted(pickle.Unpickler):
    extra: dict = {}

    def find_class(self, module: str, name: str):
        if (module, name) in self.extra:
            return self.extra[module, name]
        if (module, name) not in _ALLOWED:
            raise pickle.UnpicklingError(f"refused global {module}.{name}")
        return super().find_class(module, name)


class _ModelRestricted(_Restricted):
    extra = _MODEL_GLOBALS


def load_restricted(data: bytes, source: str):
    """Unpickle ``data`` admitting only numpy arrays, containers and scalars; InputError otherwise."""
    try:
        return _Restricted(io.BytesIO(data), encoding="latin1").load()
    except _ERRORS as exc:
        raise InputError(source, f"not a plain-data pickle ({exc})", "unreadable") from None


def load_model_pickle(data: bytes, source: str):
    """Unpickle a model file (FLAME's ``generic_model.pkl``, ``flame2023.pkl``): what
    ``load_restricted`` admits, and chumpy arrays and scipy sparse matrices as ``ChumpyArray`` /
    ``SparseMatrix`` (module docstring); InputError otherwise."""
    try:
        return _ModelRestricted(io.BytesIO(data), encoding="latin1").load()
    except _ERRORS as exc:
        raise InputError(source, f"not a model pickle of arrays ({exc})", "unreadable") from None
