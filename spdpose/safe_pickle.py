"""Loading the NOCS dataset's pickles without letting them run code.

A pickle names the callables that rebuild its objects, and loading it calls them: a crafted file
can call ``os.system``. :func:`load_pickle` admits only what numpy arrays, numpy scalars and
dtypes need to be rebuilt, plus the plain containers; any other name is refused with an
:class:`~spdpose.errors.InputError` that names the file and the refused class.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import numpy as np

from spdpose.errors import InputError

#: (module, name) pairs a pickle may refer to. numpy moved ``core`` to ``_core`` in 2.0; both
#: spellings are accepted and resolved against the installed numpy.
_NUMPY_CORE = {
    ("multiarray", "_reconstruct"),
    ("multiarray", "scalar"),
    ("numeric", "_frombuffer"),
}
_NUMPY_TOP = {"ndarray", "dtype"}
_BUILTINS = {"set", "frozenset", "list", "dict", "tuple", "bytearray", "complex", "slice"}


def _numpy_core(submodule: str, name: str) -> object:
    import importlib

    for base in ("numpy._core", "numpy.core"):
        try:
            module = importlib.import_module(f"{base}.{submodule}")
        except ImportError:
            continue
        if hasattr(module, name):
            return getattr(module, name)
    raise AttributeError(name)  # pragma: no cover - every supported numpy has them


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that resolves only numpy array/scalar/dtype rebuilders and plain builtins.

    Args:
        file: the binary stream to read.
        source: the file name used in error messages.
    """

    def __init__(self, file: io.BufferedIOBase, source: str):
        super().__init__(file, encoding="latin1")
        self._source = source

    def find_class(self, module: str, name: str) -> object:
        """Resolve an allowed global; refuse every other one."""
        if module in ("numpy.core.multiarray", "numpy._core.multiarray", "numpy.core.numeric",
                      "numpy._core.numeric"):
            sub = module.rsplit(".", 1)[1]
            if (sub, name) in _NUMPY_CORE:
                return _numpy_core(sub, name)
        elif module == "numpy" and name in _NUMPY_TOP:
            return getattr(np, name)
        elif module in ("builtins", "__builtin__") and name in _BUILTINS:
            import builtins

            return getattr(builtins, name)
        elif module == "_codecs" and name == "encode":
            # Protocol 2 stores bytes as a latin-1 string re-encoded by this function.
            import codecs

            return codecs.encode
        elif module == "collections" and name == "OrderedDict":
            import collections

            return collections.OrderedDict
        raise InputError(
            self._source, f"refusing to unpickle {module}.{name}: only numpy arrays and plain "
            "containers are allowed in dataset, result and detection pickles")


def load_pickle(path: str | Path) -> object:
    """Load a pickle that may hold only numpy arrays, numpy scalars and plain containers.

    Raises:
        InputError: the file is unreadable, not a pickle, or names anything else.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from None
    try:
        return RestrictedUnpickler(io.BytesIO(data), str(path)).load()
    except InputError:
        raise
    except Exception as err:  # any failure to parse a foreign file is bad input
        raise InputError(path, f"not a readable pickle ({type(err).__name__}: {err})") from None
