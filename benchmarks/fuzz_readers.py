"""Bounded-time fuzzing of spdpose's file readers (issue 9).

Each target writes the fuzzer's bytes to a file and hands it to the readers ``spdpose predict``
uses; an :class:`~spdpose.errors.InputError` is the documented answer to bad input, anything else
(an uncaught exception, a hang, a memory blow-up) is a crash:

- ``image``: ``read_rgb``, ``read_depth`` (PNG, JPEG and ``.npy``; mm and TUM scales),
  ``read_nocs_map``
- ``intrinsics``: ``load_intrinsics`` on ``.json``, ``.txt`` and ``.npy``, then ``check_image``
- ``mask``: ``read_instance_mask`` and ``detections_from_files`` (every id labelled)
- ``meta``: ``read_meta`` and ``detections_from_files`` with a fixed mask
- ``detections``: ``load_detections`` on JSON detection files and result pickles, and the
  ``--labels`` JSON

The engine is atheris (coverage-guided libFuzzer, ``pip install atheris``) when it is installed,
else hypothesis (seed files mutated by generated edit lists). Either starts from a corpus of
small valid files written by this script. Crashing inputs are saved under ``--crashes`` with the
traceback; each one found so far is a regression test in ``tests/robustness/``.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/fuzz_readers.py --seconds 750 --crashes /tmp/fuzz-crashes
    .venv/bin/python benchmarks/fuzz_readers.py --seconds 60 --engine hypothesis --targets meta

``--seconds`` is the total, shared out among the targets (atheris: each target's worker also
takes about 20 s to start); the report is one line per target and the exit code is 1 when
anything crashed or hung. The run of record is in docs/robustness.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator
from pathlib import Path

os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

TARGETS = ("image", "intrinsics", "mask", "meta", "detections")

#: The frame size the mask, meta and detection targets check against.
FRAME = (12, 16)

#: Seconds one input may take before it counts as a hang.
HANG_S = 20


def _scratch_dir() -> Path:
    shm = Path("/dev/shm")
    base = shm if shm.is_dir() and os.access(shm, os.W_OK) else None
    return Path(tempfile.mkdtemp(prefix="spdpose-fuzz-", dir=base))


# ---------------------------------------------------------------------------------------------
# targets: bytes -> readers; InputError is the expected outcome for bad bytes


class Target:
    """One fuzz target: files in ``scratch``, a variant picked by the first input byte."""

    def __init__(self, name: str, scratch: Path):
        self.name = name
        self.scratch = scratch
        self._fixed = scratch / "fixed"
        self._fixed.mkdir(exist_ok=True)
        import cv2
        import numpy as np

        h, w = FRAME
        mask = np.full((h, w, 3), 255, np.uint8)
        mask[2:6, 3:9, 2] = 1
        mask[7:11, 8:14, 2] = 2
        cv2.imwrite(str(self._fixed / "mask.png"), mask)
        labels = {str(i): "mug" for i in range(1, 255)}
        (self._fixed / "labels.json").write_text(json.dumps(labels))

    def _write(self, suffix: str, data: bytes) -> Path:
        path = self.scratch / f"input{suffix}"
        path.write_bytes(data)
        return path

    def __call__(self, data: bytes) -> None:
        """Run the readers on ``data``; raises anything that is not an InputError."""
        from spdpose.errors import InputError

        if not data:
            return
        variant, body = data[0], data[1:]
        with contextlib.suppress(InputError):
            getattr(self, f"_{self.name}")(variant, body)

    def _image(self, variant: int, body: bytes) -> None:
        from spdpose.io.images import read_depth, read_rgb
        from spdpose.io.nocs_files import read_nocs_map

        kind = variant % 6
        if kind == 0:
            read_rgb(self._write(".png", body), [])
        elif kind == 1:
            read_rgb(self._write(".jpg", body), [])
        elif kind == 2:
            read_depth(self._write(".png", body))
        elif kind == 3:
            read_depth(self._write(".png", body), 5000.0)
        elif kind == 4:
            read_depth(self._write(".npy", body))
        else:
            read_nocs_map(self._write(".png", body))

    def _intrinsics(self, variant: int, body: bytes) -> None:
        from spdpose.io.intrinsics import load_intrinsics

        suffix = (".json", ".txt", ".npy")[variant % 3]
        intr = load_intrinsics(self._write(suffix, body))
        assert intr.fx > 0 and intr.fy > 0, intr
        intr.check_image(640, 480, "fuzz")

    def _mask(self, variant: int, body: bytes) -> None:
        from spdpose.detect.detection import detections_from_files
        from spdpose.io.nocs_files import read_instance_mask

        path = self._write(".png", body)
        ids = read_instance_mask(path)
        dets = detections_from_files(path, ids.shape, labels_path=self._fixed / "labels.json")
        for det in dets:
            assert det.mask.any() and det.bbox[2] > det.bbox[0] and det.bbox[3] > det.bbox[1]

    def _meta(self, variant: int, body: bytes) -> None:
        from spdpose.detect.detection import detections_from_files
        from spdpose.io.nocs_files import read_meta

        path = self._write("_meta.txt", body)
        if variant % 2:
            read_meta(path)
        else:
            detections_from_files(self._fixed / "mask.png", FRAME, meta_path=path)

    def _detections(self, variant: int, body: bytes) -> None:
        from spdpose.detect.detection import detections_from_files
        from spdpose.detect.files import load_detections

        kind = variant % 3
        if kind == 2:
            detections_from_files(self._fixed / "mask.png", FRAME,
                                  labels_path=self._write(".json", body))
            return
        path = self._write((".json", ".pkl")[kind], body)
        for det in load_detections(path, FRAME, score_threshold=0.0):
            assert det.mask.shape == FRAME and 0.0 <= det.score <= 1.0, det


# ---------------------------------------------------------------------------------------------
# seed corpus: small valid files of every variant


def seeds(target: str) -> list[bytes]:
    """Valid inputs of a target (first byte: the variant), for the fuzzers to start from."""
    import cv2
    import numpy as np

    def enc(ext: str, img: np.ndarray, *params: int) -> bytes:
        ok, buf = cv2.imencode(ext, img, list(params))
        assert ok
        return buf.tobytes()

    def npy(arr: np.ndarray) -> bytes:
        import io

        out = io.BytesIO()
        np.save(out, arr)
        return out.getvalue()

    rng = np.random.default_rng(0)
    h, w = FRAME
    colour = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = rng.integers(300, 3000, (h, w), dtype=np.uint16)
    if target == "image":
        return [b"\x00" + enc(".png", colour), b"\x00" + enc(".png", colour[:, :, 0]),
                b"\x00" + enc(".png", (colour.astype(np.uint16) * 257)),
                b"\x01" + enc(".jpg", colour), b"\x01" + enc(".jpg", colour, cv2.IMWRITE_JPEG_PROGRESSIVE, 1),
                b"\x02" + enc(".png", depth), b"\x03" + enc(".png", depth * 5),
                b"\x02" + enc(".png", np.dstack([np.zeros((h, w), np.uint8), (depth // 256).astype(np.uint8),
                                                 (depth % 256).astype(np.uint8)])),
                b"\x04" + npy(depth.astype(np.float32) / 1000), b"\x04" + npy(depth),
                b"\x05" + enc(".png", colour)]
    if target == "intrinsics":
        return [b"\x00" + json.dumps({"fx": 500.0, "fy": 500.0, "cx": 320, "cy": 240}).encode(),
                b"\x00" + json.dumps({"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640,
                                      "height": 480}).encode(),
                b"\x00" + json.dumps({"width": 640, "height": 480, "intrinsic_matrix":
                                      [500, 0, 0, 0, 500, 0, 320, 240, 1]}).encode(),
                b"\x00" + json.dumps({"K": [[500, 0, 320], [0, 500, 240], [0, 0, 1]]}).encode(),
                b"\x00" + json.dumps([[500, 0, 320], [0, 500, 240], [0, 0, 1]]).encode(),
                b"\x01" + b"500 0 320\n0 500 240\n0 0 1\n",
                b"\x02" + npy(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))]
    if target == "mask":
        mask = np.full((h, w, 3), 255, np.uint8)
        mask[2:6, 3:9, 2] = 1
        mask[7:11, 8:14, 2] = 2
        return [b"\x00" + enc(".png", mask), b"\x00" + enc(".png", mask[:, :, 2]),
                b"\x00" + enc(".png", mask[:, :, 2].astype(np.uint16) * 300)]
    if target == "meta":
        return [b"\x00" + b"1 6 mug_0\n2 4 can_1\n", b"\x01" + b"1 6 02876657 abc\n2 0 x\n",
                b"\x00" + b"2 4 m\n1 1 b\n3 2 c\n"]
    if target == "detections":
        full = np.zeros(FRAME, bool)
        full[2:6, 3:9] = True
        from spdpose.detect.files import rle_encode

        doc = {"detections": [{"category": "mug", "score": 0.9, "mask": rle_encode(full),
                               "bbox": [3, 2, 9, 6], "instance_id": 4}]}
        result = {"rois": np.array([[2, 3, 6, 9]], np.int32), "class_ids": np.array([6]),
                  "scores": np.array([0.9], np.float32), "masks": full[:, :, None]}
        return [b"\x00" + json.dumps(doc).encode(), b"\x00" + json.dumps(doc["detections"]).encode(),
                b"\x01" + pickle.dumps(result, protocol=2), b"\x01" + pickle.dumps(result, protocol=4),
                b"\x02" + json.dumps({"1": "mug", "2": {"category": "can", "score": 0.5}}).encode(),
                b"\x02" + json.dumps([{"instance_id": 1, "category": "mug"},
                                      {"instance_id": 2, "category": "bowl"}]).encode()]
    raise ValueError(target)


def write_corpus(target: str, folder: Path) -> Path:
    """The seeds of a target as files in ``folder`` (atheris reads and extends it)."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, data in enumerate(seeds(target)):
        (folder / f"seed{k:02d}").write_bytes(data)
    return folder


# ---------------------------------------------------------------------------------------------
# engines


def _save_crash(crashes: Path, target: str, data: bytes, text: str) -> Path:
    import hashlib

    crashes.mkdir(parents=True, exist_ok=True)
    name = f"{target}-{hashlib.sha1(data).hexdigest()[:12]}"
    (crashes / f"{name}.bin").write_bytes(data)
    (crashes / f"{name}.txt").write_text(text)
    return crashes / f"{name}.bin"


def run_atheris(target: str, seconds: int, crashes: Path, rss_mb: int) -> None:
    """Worker: fuzz one target with atheris for ``seconds`` (libFuzzer prints the statistics)."""
    import atheris

    with atheris.instrument_imports():
        import spdpose.detect.detection  # noqa: F401
        import spdpose.detect.onnx_segmenter  # noqa: F401
        import spdpose.geometry.camera  # noqa: F401
        import spdpose.io.images  # noqa: F401
        import spdpose.io.nocs_files  # noqa: F401
        import spdpose.io.safe_pickle  # noqa: F401
    scratch = _scratch_dir()
    corpus = write_corpus(target, scratch / "corpus")
    fn = Target(target, scratch)
    crashes.mkdir(parents=True, exist_ok=True)
    argv = [sys.argv[0], f"-max_total_time={seconds}", f"-timeout={HANG_S}",
            f"-rss_limit_mb={rss_mb}", "-max_len=65536", "-print_final_stats=1",
            f"-artifact_prefix={crashes}/{target}-", str(corpus)]
    atheris.Setup(argv, fn)
    atheris.Fuzz()


class _Hang(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: int) -> Iterator[None]:
    def alarm(signum, frame):  # noqa: ARG001
        raise _Hang(f"input took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _mutations():
    """A hypothesis strategy of (seed index, edit list) pairs."""
    from hypothesis import strategies as st

    pos = st.integers(0, 1 << 16)
    edit = st.one_of(
        st.tuples(st.just("flip"), pos, st.integers(0, 7)),
        st.tuples(st.just("set"), pos, st.integers(0, 255)),
        st.tuples(st.just("insert"), pos, st.binary(min_size=1, max_size=16)),
        st.tuples(st.just("delete"), pos, st.integers(1, 64)),
        st.tuples(st.just("truncate"), pos, st.just(0)),
        st.tuples(st.just("int32"), pos, st.sampled_from([0, 1, 255, 32001, 65535, 2**31 - 1, 2**31,
                                                          2**32 - 1, -1 & 0xFFFFFFFF])),
        st.tuples(st.just("variant"), st.integers(0, 255), st.just(0)),
    )
    return st.tuples(st.integers(0, 1000), st.lists(edit, max_size=8)), st.binary(max_size=512)


def _apply(seed: bytes, edits: list[tuple]) -> bytes:
    data = bytearray(seed)
    for op, at, value in edits:
        i = at % (len(data) + 1)
        if op == "flip" and i < len(data):
            data[i] ^= 1 << value
        elif op == "set" and i < len(data):
            data[i] = value
        elif op == "insert":
            data[i:i] = value
        elif op == "delete":
            del data[i:i + value]
        elif op == "truncate":
            del data[max(i, 1):]
        elif op == "int32":
            data[i:i + 4] = value.to_bytes(4, "big" if at % 2 else "little")
        elif op == "variant" and data:
            data[0] = at
    return bytes(data)


def run_hypothesis(target: str, seconds: int, crashes: Path) -> dict:
    """Fuzz one target in-process with hypothesis until ``seconds`` have passed."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st

    scratch = _scratch_dir()
    fn = Target(target, scratch)
    pool = seeds(target)
    mutation, raw = _mutations()
    stats = {"target": target, "engine": "hypothesis", "execs": 0, "crashes": 0, "slowest_s": 0.0}
    found: list[Path] = []

    @settings(max_examples=500, deadline=None, database=None, derandomize=False,
              phases=[Phase.generate], suppress_health_check=list(HealthCheck))
    @given(st.one_of(mutation.map(lambda m: _apply(pool[m[0] % len(pool)], m[1])),
                     raw.map(lambda b: bytes([b[0] if b else 0]) + pool[len(b) % len(pool)][1:64] + b)))
    def one(data: bytes) -> None:
        stats["execs"] += 1
        t0 = time.perf_counter()
        try:
            with _time_limit(HANG_S):
                fn(data)
        except Exception:  # noqa: BLE001 - everything but InputError is a finding
            found.append(_save_crash(crashes, target, data, traceback.format_exc()))
            stats["crashes"] += 1
        stats["slowest_s"] = max(stats["slowest_s"], time.perf_counter() - t0)

    end = time.monotonic() + seconds
    with _quiet_stderr():  # libpng and OpenCV print every complaint; the verdicts are kept
        while time.monotonic() < end:
            one()
    shutil.rmtree(scratch, ignore_errors=True)
    stats["findings"] = [str(p) for p in found]
    return stats


def _atheris_available() -> bool:
    try:
        import atheris  # noqa: F401
    except ImportError:
        return False
    return True


_DONE = re.compile(r"#(\d+)\s+DONE\s+cov: (\d+) ft: (\d+) corp: (\d+)")


def main(argv: list[str] | None = None) -> int:
    """Fuzz the selected targets for the given total time; print one line per target."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=int, default=600, help="total time, shared by the targets")
    ap.add_argument("--targets", default=",".join(TARGETS), help="comma-separated subset")
    ap.add_argument("--engine", choices=("auto", "atheris", "hypothesis"), default="auto")
    ap.add_argument("--crashes", type=Path, default=Path("fuzz-crashes"),
                    help="folder for crashing inputs and their tracebacks")
    ap.add_argument("--rss-mb", type=int, default=3072, help="atheris: memory limit per worker")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        run_atheris(args.worker, args.seconds, args.crashes, args.rss_mb)
        return 0
    targets = [t for t in args.targets.split(",") if t]
    unknown = set(targets) - set(TARGETS)
    if unknown:
        ap.error(f"unknown targets {sorted(unknown)}; known: {', '.join(TARGETS)}")
    engine = args.engine
    if engine == "auto":
        engine = "atheris" if _atheris_available() else "hypothesis"
    per_target = max(1, args.seconds // len(targets))
    print(f"fuzzing {', '.join(targets)} with {engine}, {per_target} s each", flush=True)
    failed = False
    t_start = time.monotonic()
    for target in targets:
        t0 = time.monotonic()
        if engine == "hypothesis":
            stats = run_hypothesis(target, per_target, args.crashes)
            ok = stats["crashes"] == 0
            line = (f"{target}: {stats['execs']} inputs, {stats['crashes']} crashes, slowest "
                    f"{stats['slowest_s']:.2f} s")
        else:
            proc = subprocess.run(
                [sys.executable, __file__, "--worker", target, "--seconds", str(per_target),
                 "--crashes", str(args.crashes), "--rss-mb", str(args.rss_mb)],
                capture_output=True, text=True, check=False)
            log = proc.stdout + proc.stderr
            done = _DONE.search(log)
            ok = proc.returncode == 0
            line = (f"{target}: {done.group(1)} inputs, cov {done.group(2)}, ft {done.group(3)}, "
                    f"corpus {done.group(4)}" if done else f"{target}: no final statistics")
            if not ok:
                tail = "\n".join(log.strip().splitlines()[-40:])
                line += f"; CRASH (exit {proc.returncode}):\n{tail}"
        failed |= not ok
        print(f"{line} [{time.monotonic() - t0:.0f} s]", flush=True)
    print(f"total {time.monotonic() - t_start:.0f} s; {'CRASHES FOUND' if failed else 'no crash'}",
          flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
