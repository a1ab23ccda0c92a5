import os
import pickle

import numpy as np
import pytest

from spdpose.errors import InputError
from spdpose.io.safe_pickle import load_pickle

from ..conftest import shared_data


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > pwned.txt",))


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_numpy_and_plain_containers_load(tmp_path, protocol):
    data = {"class_ids": np.array([1, 6], np.int32), "poses": np.eye(4, dtype=np.float32)[None],
            "names": ["a", "b"], "t": (1, 2.5, None), "s": {1, 2}, "x": np.float32(2.5),
            "obj": np.array([{"k": 1}, None], dtype=object)}
    path = tmp_path / "ok.pkl"
    path.write_bytes(pickle.dumps(data, protocol=protocol))
    back = load_pickle(path)
    np.testing.assert_array_equal(back["class_ids"], data["class_ids"])
    assert back["poses"].dtype == np.float32
    assert back["names"] == ["a", "b"] and back["t"] == (1, 2.5, None) and back["s"] == {1, 2}
    assert back["x"] == np.float32(2.5)
    assert back["obj"][0] == {"k": 1}


def test_os_system_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"gt_class_ids": _Evil()}))
    with pytest.raises(InputError) as err:
        load_pickle(path)
    message = str(err.value)
    assert "evil.pkl" in message
    assert "system" in message and "refusing" in message
    assert not (tmp_path / "pwned.txt").exists()


def test_other_classes_refused(tmp_path):
    from collections import Counter

    path = tmp_path / "c.pkl"
    path.write_bytes(pickle.dumps(Counter("abc")))
    with pytest.raises(InputError, match="collections.Counter"):
        load_pickle(path)


def test_not_a_pickle(tmp_path):
    path = tmp_path / "junk.pkl"
    path.write_bytes(b"this is not a pickle")
    with pytest.raises(InputError, match="not a readable pickle"):
        load_pickle(path)


class _Stream:
    """A pickle written opcode by opcode, as another numpy version's pickler would write it:
    the global names are whatever the test says, not what the installed numpy writes.
    """

    def __init__(self, protocol):
        self.protocol = protocol
        self.out = bytearray(b"\x80" + bytes([protocol]))  # PROTO

    def text(self, s):
        raw = s.encode("utf-8")
        self.out += b"X" + len(raw).to_bytes(4, "little") + raw  # BINUNICODE

    def int1(self, v):
        self.out += b"K" + bytes([v])  # BININT1

    def int4(self, v):
        self.out += b"J" + v.to_bytes(4, "little", signed=True)  # BININT

    def glob(self, module, name):
        if self.protocol < 4:
            self.out += b"c" + f"{module}\n{name}\n".encode()  # GLOBAL
        else:
            for s in (module, name):
                self.out += b"\x8c" + bytes([len(s)]) + s.encode()  # SHORT_BINUNICODE
            self.out += b"\x93"  # STACK_GLOBAL

    def data(self, raw):
        if self.protocol < 3:  # protocol 2 has no bytes opcode: _codecs.encode(str, latin1)
            self.glob("_codecs", "encode")
            self.text(raw.decode("latin1"))
            self.text("latin1")
            self.out += b"\x86R"  # TUPLE2 REDUCE
        else:
            self.out += b"C" + bytes([len(raw)]) + raw  # SHORT_BINBYTES

    def dtype(self, code, order):
        self.glob("numpy", "dtype")
        self.text(code)
        self.out += b"\x89\x88\x87R"  # NEWFALSE NEWTRUE TUPLE3 REDUCE
        self.out += b"("  # MARK: the dtype's state (version 3)
        self.int1(3)
        self.text(order)
        self.out += b"NNN"
        self.int4(-1)
        self.int4(-1)
        self.int1(0)
        self.out += b"tb"  # TUPLE BUILD

    def array_int32(self, module, values):
        """``_reconstruct(ndarray, (0,), b'b')`` then its state, as numpy's __reduce__ has it."""
        self.glob(module, "_reconstruct")
        self.glob("numpy", "ndarray")
        self.int1(0)
        self.out += b"\x85"  # TUPLE1
        self.data(b"b")
        self.out += b"\x87R"  # TUPLE3 REDUCE
        self.out += b"("
        self.int1(1)
        self.int1(len(values))
        self.out += b"\x85"
        self.dtype("i4", "<")
        self.out += b"\x89"
        self.data(b"".join(v.to_bytes(4, "little", signed=True) for v in values))
        self.out += b"tb"

    def scalar_float32(self, module, raw):
        self.glob(module, "scalar")
        self.dtype("f4", "<")
        self.data(raw)
        self.out += b"\x86R"

    def dict_of(self, items):
        self.out += b"}("  # EMPTY_DICT MARK
        for key, write in items:
            self.text(key)
            write()
        self.out += b"u."  # SETITEMS STOP
        return bytes(self.out)


#: The module each numpy generation names for _reconstruct and scalar: 1.x before 1.16, 1.16 to
#: 1.26 (the reference's detection pickles), 2.x (and the C module's name under 2.x).
_SPELLINGS = ["numpy.core.multiarray", "numpy.core._multiarray_umath", "numpy._core.multiarray",
              "numpy._core._multiarray_umath"]


@pytest.mark.parametrize("protocol", [2, 4])
@pytest.mark.parametrize("module", _SPELLINGS)
def test_pickles_of_every_numpy_generation_load(tmp_path, module, protocol):
    s = _Stream(protocol)
    # 2.5 as a float32: sign 0, exponent 128, mantissa 0.25 -> 0x40200000
    path = tmp_path / "old.pkl"
    path.write_bytes(s.dict_of([
        ("class_ids", lambda: s.array_int32(module, [1, 6, -3])),
        ("score", lambda: s.scalar_float32(module, bytes([0, 0, 0x20, 0x40]))),
    ]))
    back = load_pickle(path)
    assert back["class_ids"].dtype == np.int32 and back["class_ids"].tolist() == [1, 6, -3]
    assert isinstance(back["score"], np.float32) and float(back["score"]) == 2.5
    if module == "numpy._core.multiarray":  # the installed numpy's own spelling: the stream is
        plain = pickle.loads(path.read_bytes())  # one the unrestricted pickle reads alike
        assert plain["class_ids"].tolist() == [1, 6, -3] and plain["score"] == back["score"]


@pytest.mark.parametrize("package", ["numpy.core", "numpy._core"])
def test_frombuffer_of_both_packages_loads(tmp_path, package):
    """Protocol 5's array form: ``_frombuffer(buffer, dtype, shape, order)``."""
    s = _Stream(5)
    s.glob(f"{package}.numeric", "_frombuffer")
    s.out += b"("  # MARK
    s.data(bytes([7, 0, 0, 0, 9, 0, 0, 0]))
    s.dtype("i4", "<")
    s.int1(2)
    s.out += b"\x85"
    s.text("C")
    s.out += b"tR."  # TUPLE REDUCE STOP
    path = tmp_path / "p5.pkl"
    path.write_bytes(bytes(s.out))
    back = load_pickle(path)
    assert back.dtype == np.int32 and back.tolist() == [7, 9]


@pytest.mark.parametrize("protocol", [2, 4])
@pytest.mark.parametrize("module, name", [
    *[(m, "fromstring") for m in _SPELLINGS],  # an allowed module, a function outside the list
    *[(m, "_frombuffer") for m in _SPELLINGS],  # ... and one that lives elsewhere
    ("numpy.core.numeric", "_reconstruct"),
    ("numpy._core.numeric", "scalar"),
    ("numpy.core.umath", "_reconstruct"),  # a numpy module not on the list
    ("numpy.testing._private.utils", "runstring"),  # exec of a string
    ("numpy.core._multiarray_umath.os", "system"),
])
def test_other_numpy_names_are_refused_in_every_spelling(tmp_path, module, name, protocol):
    s = _Stream(protocol)
    path = tmp_path / "bad.pkl"
    path.write_bytes(s.dict_of([("x", lambda: s.array_int32(module, [1])
                                 if name == "_reconstruct" else s.glob(module, name))]))
    with pytest.raises(InputError, match=f"bad.pkl.*refusing to unpickle {module}.{name}"):
        load_pickle(path)


def test_the_reference_detections_pickle_loads():
    """SPD's own Mask R-CNN detections, a numpy 1.x pickle (numpy.core._multiarray_umath)."""
    path = shared_data("real", "real275-scene5-0001", "0001_mrcnn.pkl")
    doc = load_pickle(path)
    assert sorted(doc) == ["class_ids", "masks", "rois", "scores"]
    assert doc["masks"].shape == (480, 640, len(doc["class_ids"])) and doc["masks"].dtype == bool
