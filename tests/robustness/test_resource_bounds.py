"""Oversized and hostile files are refused within bounded memory: measured as the growth of the
peak RSS of a fresh process over its baseline after the imports, while it meets all of them (a
12000x9000 PNG and JPEG, 2 GiB depth files, PNG chunks, PGM and BMP headers, pickles and RLE
masks that claim gigabytes).

The peak is the process's ``VmHWM`` (``/proc/self/status``), which belongs to the process's own
address space and starts afresh at ``exec``. ``getrusage(RUSAGE_SELF).ru_maxrss`` does not: Linux
carries the parent's peak over into the child (``fork`` then ``exec``), so under pytest it read
the test runner's peak (893 MiB), not the probe's.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from .bad_inputs import write_png_stream

#: Growth of the peak RSS allowed over the baseline (the imports of spdpose, numpy, OpenCV and
#: onnxruntime, about 95 MiB) while refusing all the files. Decoding the smallest of the refused
#: images would take 103 MiB (12000x9000 grey), the others gigabytes.
GROWTH_LIMIT_MIB = 48

#: Peak RSS allowed for the whole probe process.
LIMIT_MIB = 400

#: What the control case allocates (and touches): the measurement must see it.
CONTROL_MIB = 256

PROBE = textwrap.dedent("""
    import json, sys
    from pathlib import Path

    def peak_mib():
        # VmHWM: this address space's peak, reset by exec (ru_maxrss inherits the parent's)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
        raise RuntimeError("no VmHWM")

    from spdpose.errors import InputError
    from spdpose.io.images import read_depth, read_rgb
    from spdpose.io.safe_pickle import load_pickle
    from spdpose.detect.files import load_detections
    import numpy as np

    def control(path):
        block = np.ones(int(sys.argv[3]) << 17)  # float64: argv[3] MiB, every page touched
        raise InputError(path, f"control allocated {block.nbytes >> 20} MiB")

    folder = Path(sys.argv[1])
    readers = {"png": read_rgb, "jpg": read_rgb, "depth_png": read_depth, "depth_npy": read_depth,
               "chunk": read_rgb, "pgm": read_rgb, "bmp": read_rgb, "memo": load_pickle,
               "bytearray": load_pickle,
               "reconstruct": load_pickle, "rle": lambda p: load_detections(p, (480, 640)),
               "control": control}
    out = {"baseline_mib": peak_mib()}
    for name in sys.argv[2].split(","):
        path = next(folder.glob(name + ".*"))
        try:
            readers[name](path)
            out[name] = "ACCEPTED"
        except InputError as err:
            out[name] = err.problem
    out["peak_mib"] = peak_mib()
    print(json.dumps(out))
""")

HOSTILE = ("png", "jpg", "depth_png", "depth_npy", "chunk", "pgm", "bmp", "memo", "bytearray", "reconstruct",
           "rle")


def _probe(folder: Path, cases: tuple[str, ...]) -> dict:
    res = subprocess.run([sys.executable, "-c", PROBE, str(folder), ",".join(cases),
                          str(CONTROL_MIB)], capture_output=True, text=True, timeout=300,
                         check=False)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def _hostile_files(folder: Path) -> None:
    write_png_stream(folder / "png.png", 12000, 9000)
    ok, jpg = cv2.imencode(".jpg", np.zeros((90, 120, 3), np.uint8))
    data = jpg.tobytes()
    sof = data.index(b"\xff\xc0")
    (folder / "jpg.jpg").write_bytes(data[:sof + 5] + (9000).to_bytes(2, "big")
                                     + (12000).to_bytes(2, "big") + data[sof + 9:])
    ok, png = cv2.imencode(".png", np.full((480, 640), 800, np.uint16))
    with open(folder / "depth_png.png", "wb") as fh:
        fh.write(png.tobytes())
        fh.truncate(2 << 30)  # sparse: 2 GiB long, a few kB on disk
    np.lib.format.open_memmap(folder / "depth_npy.npy", mode="w+", dtype=np.uint16,
                              shape=(40000, 25000)).flush()
    ok, small = cv2.imencode(".png", np.zeros((12, 16), np.uint8))
    small = small.tobytes()
    iend = small.index(b"IEND") - 4
    (folder / "chunk.png").write_bytes(small[:iend] + (3_500_000_000).to_bytes(4, "big") + b"tEXt"
                                       + b"x" * 64 + small[iend:])
    # formats whose size spdpose does not read from the header: OpenCV must not allocate the
    # declared 30000x30000 (2.5 GiB as RGB) for a 1 kB file
    (folder / "pgm.png").write_bytes(b"P6\n30000 30000\n255\n" + bytes(1000))
    (folder / "bmp.png").write_bytes(struct.pack("<2sIHHI", b"BM", 0, 0, 0, 54) + struct.pack(
        "<IiiHHIIiiII", 40, 30000, 30000, 1, 24, 0, 0, 0, 0, 0, 0) + bytes(1000))
    (folder / "memo.pkl").write_bytes(b"\x80\x04]r" + (2**31).to_bytes(4, "little") + b".")
    (folder / "bytearray.pkl").write_bytes(b"\x80\x02c__builtin__\nbytearray\n\x8a\x05\x00\x00"
                                           b"\x00\x00\x04\x85R.")  # bytearray(2**34)
    (folder / "reconstruct.pkl").write_bytes(
        b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n\x8a\x05\x00\x00\x00\x80"
        b"\x00\x85U\x01O\x87R.")  # an object array of 2**31 Nones: 16 GiB
    (folder / "rle.json").write_text(json.dumps([{"category": "mug", "mask": {
        "size": [200_000, 100_000], "counts": [20_000_000_000]}}]))


def test_hostile_files_are_refused_within_bounded_memory(tmp_path):
    if not Path("/proc/self/status").is_file():
        pytest.skip("needs Linux /proc/self/status (VmHWM)")
    _hostile_files(tmp_path)
    out = _probe(tmp_path, HOSTILE)
    baseline, peak = out.pop("baseline_mib"), out.pop("peak_mib")
    assert peak - baseline < GROWTH_LIMIT_MIB, (baseline, peak)
    assert peak < LIMIT_MIB, (baseline, peak)
    assert out == {
        "png": "12000x9000 image is larger than 64000000 pixels",
        "jpg": "12000x9000 image is larger than 64000000 pixels",
        "depth_png": "depth image file of 2147483648 bytes is larger than the 1073741824 bytes "
                     "allowed",
        "depth_npy": "depth array of (40000, 25000) is larger than 64000000 pixels",
        "chunk": "not a readable colour image (truncated or corrupt PNG: a chunk extends past the "
                 "end of the file)",
        "pgm": "not a readable colour image (corrupt or unsupported format)",
        "bmp": "not a readable colour image (corrupt or unsupported format)",
        "memo": "refusing to unpickle: memo index 2147483648 is larger than the file",
        "bytearray": "refusing to unpickle bytearray(17179869184): a pickle may rebuild stored "
                     "bytes, not allocate them",
        "reconstruct": "refusing to unpickle numpy _reconstruct of shape (2147483648,): numpy "
                       "pickles rebuild arrays from their stored data",
        "rle": "detection 0: mask is 100000x200000, the frame is 640x480",
    }


def test_the_memory_probe_sees_a_real_allocation(tmp_path):
    """The bound above can fail: a reader that allocates CONTROL_MIB shows up in the growth,
    whatever the peak of the parent (pytest) process was."""
    if not Path("/proc/self/status").is_file():
        pytest.skip("needs Linux /proc/self/status (VmHWM)")
    (tmp_path / "control.bin").write_bytes(b"x")
    out = _probe(tmp_path, ("control",))
    assert out["control"] == f"control allocated {CONTROL_MIB} MiB"
    growth = out["peak_mib"] - out["baseline_mib"]
    assert CONTROL_MIB - 8 < growth < CONTROL_MIB + GROWTH_LIMIT_MIB, out
    assert growth > GROWTH_LIMIT_MIB
