"""Loading the NOCS dataset's pickles without letting them run code.

A pickle names the callables that rebuild its objects, and loading it calls them: a crafted file
can call ``os.system``. :func:`load_pickle` admits only what numpy arrays, numpy scalars and
dtypes need to be rebuilt, plus the plain containers; any other name is refused with an
:class:`~spdpose.errors.InputError` that names the file and the refused class. Nor may a pickle
allocate memory out of nothing (``bytearray(N)``, numpy's ``_reconstruct`` of a large shape):
what it builds is bounded by the data it holds.
"""

from __future__ import annotations

import builtins
import codecs
import collections
import importlib
import io
import pickle
import pickletools
from collections.abc import Callable
from pathlib import Path

import numpy as np

from spdpose.errors import InputError

#: The numpy functions a pickle may call, by the module names real numpy versions write for
#: them: ``numpy.core.multiarray`` (before 1.16), ``numpy.core._multiarray_umath`` (1.16-1.26:
#: the C functions' own module), ``numpy._core.multiarray`` or ``numpy._core._multiarray_umath``
#: (2.x), and ``numeric`` in either package for protocol 5's ``_frombuffer``. Each spelling is
#: resolved against the installed numpy: the name says which function, not where it lives now.
_NUMPY_CORE = {
    f"{package}.{module}": names
    for package in ("numpy.core", "numpy._core")
    for module, names in (("multiarray", {"_reconstruct", "scalar"}),
                          ("_multiarray_umath", {"_reconstruct", "scalar"}),
                          ("numeric", {"_frombuffer"}))
}
_NUMPY_TOP = {"ndarray", "dtype"}
_BUILTINS = {"set", "frozenset", "list", "dict", "tuple", "bytes", "bytearray", "complex", "slice"}


def _numpy_core(name: str) -> object:
    """The installed numpy's ``_reconstruct``, ``scalar`` or ``_frombuffer``."""
    submodule = "numeric" if name == "_frombuffer" else "multiarray"
    for base in ("numpy._core", "numpy.core"):  # numpy.core warns on import in numpy 2
        try:
            module = importlib.import_module(f"{base}.{submodule}")
        except ImportError:
            continue
        if hasattr(module, name):
            return getattr(module, name)
    raise AttributeError(name)  # pragma: no cover - every supported numpy has them


def _reconstruct_empty(source: str, reconstruct: Callable[..., object]) -> Callable[..., object]:
    """The ``_reconstruct`` of numpy, for the empty array every numpy pickle starts from (its data
    follows in ``__setstate__``); a pickle asking for a large one would allocate it out of
    nothing (filled with None for object arrays).
    """

    def checked(subtype: object, shape: object, dtype: object) -> object:
        if int(np.prod(shape, dtype=np.float64)) != 0:
            raise InputError(source, f"refusing to unpickle numpy _reconstruct of shape {shape}: "
                             "numpy pickles rebuild arrays from their stored data")
        return reconstruct(subtype, shape, dtype)

    return checked


def _bytes_of_data(source: str, kind: type) -> Callable[..., object]:
    """``bytes`` or ``bytearray`` from stored data (protocol 2 writes ``bytes()`` for empty
    bytes); never ``bytes(N)``: N zero bytes out of nothing.
    """

    def checked(*args: object) -> object:
        if args and isinstance(args[0], int):
            raise InputError(source, f"refusing to unpickle {kind.__name__}({args[0]}): a pickle "
                             "may rebuild stored bytes, not allocate them")
        return kind(*args)

    return checked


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
        if name in _NUMPY_CORE.get(module, ()):
            found = _numpy_core(name)
            return _reconstruct_empty(self._source, found) if name == "_reconstruct" else found
        elif module == "numpy" and name in _NUMPY_TOP:
            return getattr(np, name)
        elif module in ("builtins", "__builtin__") and name in _BUILTINS:

            found = getattr(builtins, name)
            return _bytes_of_data(self._source, found) if name in ("bytes", "bytearray") else found
        elif module == "_codecs" and name == "encode":
            # Protocol 2 stores bytes as a latin-1 string re-encoded by this function.

            return codecs.encode
        elif module == "collections" and name == "OrderedDict":

            return collections.OrderedDict
        raise InputError(
            self._source, f"refusing to unpickle {module}.{name}: only numpy arrays and plain "
            "containers are allowed in dataset, result and detection pickles")


def _check_memo_indices(data: bytes, source: str) -> None:
    """Refuse memo indices no real pickle has: the C unpickler sizes its memo table by the
    largest index, so ``LONG_BINPUT 2**31`` alone would allocate gigabytes.
    """
    try:
        for opcode, arg, _ in pickletools.genops(data):
            if opcode.name in ("PUT", "BINPUT", "LONG_BINPUT") and int(arg) > len(data):
                raise InputError(source, f"refusing to unpickle: memo index {arg} is larger "
                                 "than the file")
    except InputError:
        raise
    except Exception as err:  # noqa: BLE001 - the unpickler below gives the same verdict
        raise InputError(source, f"not a readable pickle ({type(err).__name__}: {err})") from None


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
    _check_memo_indices(data, str(path))
    try:
        return RestrictedUnpickler(io.BytesIO(data), str(path)).load()
    except InputError:
        raise
    except Exception as err:  # any failure to parse a foreign file is bad input
        raise InputError(path, f"not a readable pickle ({type(err).__name__}: {err})") from None
