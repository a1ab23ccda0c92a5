import os
import pickle

import numpy as np
import pytest

from spdpose.errors import InputError
from spdpose.safe_pickle import load_pickle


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
