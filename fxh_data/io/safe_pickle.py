"""A restricted unpickler for the ecosystem's ``.pkl`` files (``templates.pkl``, VOCASET's
``subj_seq_to_idx.pkl``): numpy arrays, dicts, lists, tuples, strings and numbers only.

``pickle.load`` on a stranger's file runs whatever code the file names; this one resolves no
global except numpy's array-reconstruction helpers, so a malicious pickle fails before anything
in it runs.
"""

from __future__ import annotations

import io
import pickle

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


class _Restricted(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) not in _ALLOWED:
            raise pickle.UnpicklingError(f"refused global {module}.{name}")
        return super().find_class(module, name)


def load_restricted(data: bytes, source: str):
    """Unpickle ``data`` admitting only numpy arrays, containers and scalars; InputError otherwise."""
    try:
        return _Restricted(io.BytesIO(data), encoding="latin1").load()
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, ImportError, IndexError) as exc:
        raise InputError(source, f"not a plain-data pickle ({exc})", "unreadable") from None
