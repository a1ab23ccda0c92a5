"""Finding the frames of a batch: folder layouts, ``--pattern`` globs, and line lists (stdin or
a manifest file).

Every frame becomes a :class:`FrameTask`: its colour and depth paths *as they will be passed to
the per-frame work* (joined to INPUT as the user spelled it, never resolved, so the result
documents record the same paths ``spdpose predict`` records for the same files) and the name of
its output file relative to the output folder.

Layouts found in a folder tree (each folder is looked at once, in sorted order):

- TUM RGB-D: an association file (``assoc*.txt``: ``t_rgb rgb/x.png t_depth depth/y.png``), or
  ``rgb.txt`` + ``depth.txt``, associated by nearest time stamp (at most 20 ms apart), as TUM's
  ``associate.py`` does.
- Sibling folders: ``color/``, ``rgb/`` or ``image/`` beside ``depth/`` (Open3D, Redwood),
  matched by file stem.
- NOCS: ``NNNN_color.png`` (or ``_rgb``; ``.jpg``) with ``NNNN_depth.png`` (or ``.npy``) beside
  it; a colour image without its depth still makes a frame, which then fails with "depth image
  file not found" and is recorded.

A frame's output name mirrors the folder it was found in (relative to INPUT; for sibling-folder
and TUM layouts, the folder holding ``color/``), so ``scene_1/0000_color.png`` gives
``scene_1/0000.json``.
"""

from __future__ import annotations

import bisect
import os
import re
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from spdpose.batch.types import FrameTask
from spdpose.errors import InputError
from spdpose.io.outputs import frame_stem

COLOUR_EXTS = (".png", ".jpg", ".jpeg")
DEPTH_EXTS = (".png", ".npy")
COLOUR_DIRS = ("color", "colour", "rgb", "image")
DEPTH_DIR = "depth"
#: Largest time-stamp difference of an associated TUM colour/depth pair, seconds.
TUM_MAX_DT = 0.02

_NOCS_COLOUR = re.compile(r"^(?P<prefix>.+)_(color|colour|rgb)\.(png|jpe?g)$", re.IGNORECASE)
_ASSOCIATION = re.compile(r"^assoc.*\.txt$", re.IGNORECASE)

LAYOUT_NOCS = "nocs"
LAYOUT_SIBLING = "color/+depth/"
LAYOUT_TUM = "tum"
LAYOUT_PATTERN = "pattern"
LAYOUT_LIST = "list"


@dataclass
class DiscoveryReport:
    """What a folder walk found, for the message printed before a batch starts.

    Attributes:
        frames: tasks in discovery order.
        layouts: frame count per layout.
        folders: number of folders that held frames.
        unpaired_depth: depth images that no colour image matched (ignored).
    """

    frames: list[FrameTask] = field(default_factory=list)
    layouts: Counter = field(default_factory=Counter)
    folders: int = 0
    unpaired_depth: int = 0

    def describe(self) -> str:
        """One line: how many frames of which layouts, in how many folders."""
        if not self.frames:
            return "found no frames"
        parts = ", ".join(f"{n} {name}" for name, n in sorted(self.layouts.items()))
        problems = sum(1 for f in self.frames if f.problem is not None)
        line = f"found {len(self.frames)} frame(s) in {self.folders} folder(s): {parts}"
        if problems:
            line += f"; {problems} cannot be processed (recorded as errors)"
        if self.unpaired_depth:
            line += f"; {self.unpaired_depth} depth image(s) without colour ignored"
        return line


def _output_name(group: PurePosixPath, rgb_name: str) -> str:
    return str(group / f"{frame_stem(rgb_name)}.json")


def _relative_group(folder: Path, top: Path) -> PurePosixPath:
    rel = os.path.relpath(folder, top)
    return PurePosixPath(*Path(rel).parts) if rel != "." else PurePosixPath()


class _Collector:
    """Adds tasks to a report, marking output-name collisions as problems."""

    def __init__(self, report: DiscoveryReport):
        self.report = report
        self.names: set[str] = set()

    def add(self, rgb: Path | str, depth: Path | str, output: str, layout: str,
            problem: str | None = None) -> None:
        if problem is None and output in self.names:
            problem = f"output name {output} is already used by another frame of this batch"
        self.names.add(output)
        self.report.frames.append(FrameTask(len(self.report.frames), str(rgb), str(depth), output,
                                            layout, problem))
        self.report.layouts[layout] += 1


def _files_by_stem(folder: Path, exts: tuple[str, ...]) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for entry in sorted(folder.iterdir()):
        if entry.is_file() and entry.suffix.lower() in exts and not entry.name.startswith("."):
            found.setdefault(entry.stem, entry)
    return found


def _read_tum_list(path: Path) -> list[tuple[float, str]]:
    rows = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        tokens = line.split()
        if not tokens or tokens[0].startswith("#") or len(tokens) < 2:
            continue
        try:
            rows.append((float(tokens[0]), tokens[1]))
        except ValueError:
            continue
    return rows


def associate_tum(rgb: list[tuple[float, str]], depth: list[tuple[float, str]],
                  max_dt: float = TUM_MAX_DT) -> list[tuple[str, str]]:
    """Pair colour and depth images by time stamp as TUM's ``associate.py`` does: candidate
    pairs closer than ``max_dt`` are taken greedily from the closest, each image used once.

    Returns:
        (colour, depth) file names in colour time order.
    """
    if not rgb or not depth:
        return []
    depth_sorted = sorted(depth)
    times = [t for t, _ in depth_sorted]
    candidates = []
    for i, (t, _) in enumerate(rgb):
        k = bisect.bisect_left(times, t)
        for j in (k - 2, k - 1, k, k + 1):
            if 0 <= j < len(times) and abs(times[j] - t) < max_dt:
                candidates.append((abs(times[j] - t), i, j))
    candidates.sort()
    used_rgb, used_depth, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_rgb and j not in used_depth:
            used_rgb.add(i)
            used_depth.add(j)
            pairs.append((rgb[i][0], rgb[i][1], depth_sorted[j][1]))
    return [(r, d) for _, r, d in sorted(pairs)]


def _read_association(path: Path) -> list[tuple[str, str]]:
    pairs = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        tokens = line.split()
        if len(tokens) < 4 or tokens[0].startswith("#"):
            continue
        first, second = tokens[1], tokens[3]
        if DEPTH_DIR in PurePosixPath(first).parts and DEPTH_DIR not in PurePosixPath(second).parts:
            first, second = second, first
        pairs.append((first, second))
    return pairs


def _tum_pairs(folder: Path, names: set[str]) -> list[tuple[str, str]] | None:
    assoc = sorted(n for n in names if _ASSOCIATION.match(n))
    if assoc:
        return _read_association(folder / assoc[0])
    if "rgb.txt" in names and "depth.txt" in names:
        return associate_tum(_read_tum_list(folder / "rgb.txt"), _read_tum_list(folder / "depth.txt"))
    return None


def discover_folder(top: str | Path, *, exclude: Iterable[str | Path] = ()) -> DiscoveryReport:
    """Find the frames in a folder tree (see the module docstring for the layouts).

    Args:
        top: the INPUT folder, as given (paths of the tasks start with it).
        exclude: folders not to look into (the output folder when it lies inside INPUT).
    """
    top = Path(top)
    if not top.is_dir():
        raise InputError(top, "input folder not found")
    skip = {os.path.realpath(p) for p in exclude}
    report = DiscoveryReport()
    collect = _Collector(report)
    for dirpath, dirnames, filenames in os.walk(top):
        folder = Path(dirpath)
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".")
                             and os.path.realpath(folder / d) not in skip)
        names = set(filenames)
        before = len(report.frames)
        group = _relative_group(folder, top)
        pairs = _tum_pairs(folder, names)
        colour_dir = next((d for d in COLOUR_DIRS if d in dirnames), None)
        if pairs is not None:
            for rgb_rel, depth_rel in pairs:
                collect.add(folder / rgb_rel, folder / depth_rel,
                            _output_name(group, PurePosixPath(rgb_rel).name), LAYOUT_TUM)
            dirnames[:] = [d for d in dirnames if d not in (*COLOUR_DIRS, DEPTH_DIR)]
        elif colour_dir is not None and DEPTH_DIR in dirnames:
            colours = _files_by_stem(folder / colour_dir, COLOUR_EXTS)
            depths = _files_by_stem(folder / DEPTH_DIR, DEPTH_EXTS)
            for stem, rgb in colours.items():
                depth = depths.get(stem)
                problem = None if depth is not None else (
                    f"no depth image with stem {stem!r} in {folder / DEPTH_DIR}")
                collect.add(rgb, depth if depth is not None else folder / DEPTH_DIR / f"{stem}.png",
                            _output_name(group, rgb.name), LAYOUT_SIBLING, problem)
            report.unpaired_depth += len(set(depths) - set(colours))
            dirnames[:] = [d for d in dirnames if d not in (colour_dir, DEPTH_DIR)]
        for name in sorted(filenames):
            match = _NOCS_COLOUR.match(name)
            if match is None:
                continue
            prefix = match.group("prefix")
            depth_name = next((prefix + "_depth" + ext for ext in DEPTH_EXTS
                               if prefix + "_depth" + ext in names), prefix + "_depth.png")
            collect.add(folder / name, folder / depth_name, _output_name(group, name), LAYOUT_NOCS)
        if len(report.frames) > before:
            report.folders += 1
    return report


def _depth_for(rgb: Path) -> Path | None:
    """The depth image of a colour image by the layout rules (NOCS sibling, then ``depth/``)."""
    match = _NOCS_COLOUR.match(rgb.name)
    if match is not None:
        for ext in DEPTH_EXTS:
            candidate = rgb.with_name(match.group("prefix") + "_depth" + ext)
            if candidate.is_file():
                return candidate
        return rgb.with_name(match.group("prefix") + "_depth.png")
    if rgb.parent.name.lower() in COLOUR_DIRS:
        for ext in DEPTH_EXTS:
            candidate = rgb.parent.parent / DEPTH_DIR / (rgb.stem + ext)
            if candidate.is_file():
                return candidate
    return None


def discover_pattern(top: str | Path, pattern: str) -> DiscoveryReport:
    """Frames whose colour images match a glob relative to INPUT (``**`` recurses); each one's
    depth is found by the layout rules: ``NNNN_depth.png`` beside ``NNNN_color.png``, else the
    same stem in a ``depth/`` folder beside the colour image's ``color/`` or ``rgb/`` folder.
    """
    top = Path(top)
    if not top.is_dir():
        raise InputError(top, "input folder not found")
    report = DiscoveryReport()
    collect = _Collector(report)
    folders = set()
    for rgb in sorted(p for p in top.glob(pattern) if p.is_file()):
        depth = _depth_for(rgb)
        parent = rgb.parent.parent if rgb.parent.name.lower() in COLOUR_DIRS else rgb.parent
        folders.add(parent)
        output = _output_name(_relative_group(parent, top), rgb.name)
        if depth is None:
            collect.add(rgb, "", output, LAYOUT_PATTERN, "no depth image found for it (expected "
                        "NNNN_depth.png beside NNNN_color.png, or depth/<stem>.png)")
        else:
            collect.add(rgb, depth, output, LAYOUT_PATTERN)
    report.folders = len(folders)
    return report


def parse_line(line: str) -> tuple[str, str | None] | None:
    """One line of a frame list: ``RGB DEPTH`` (tab- or space-separated) or just the colour path
    of a NOCS-style frame. Blank lines and ``#`` comments give None.

    A line that is an existing file's path is taken whole (paths with spaces).
    """
    text = line.rstrip("\r\n")
    if not text.strip() or text.lstrip().startswith("#"):
        return None
    if "\0" in text:  # no file system has such a name; open() would raise ValueError
        raise InputError(None, f"a path with a NUL byte: {text[:200]!r}")
    if "\t" in text:
        fields = [f for f in text.split("\t") if f.strip()]
    elif os.path.isfile(text.strip()):
        fields = [text.strip()]
    else:
        fields = text.split()
    if len(fields) == 1:
        return fields[0].strip(), None
    if len(fields) == 2:
        return fields[0].strip(), fields[1].strip()
    raise InputError(None, f"expected 'RGB DEPTH' or 'RGB', got {len(fields)} fields: {text[:200]!r}")


def tasks_from_lines(lines: Iterable[str]) -> Iterator[FrameTask]:
    """Frames from a line list, lazily (stdin is consumed as it arrives). Relative paths are
    relative to the working directory. Output names are the frames' stems; a repeated one is
    recorded as a failed frame.
    """
    seen: set[str] = set()
    index = 0
    for line in lines:
        try:
            parsed = parse_line(line)
        except InputError as err:
            yield FrameTask(index, line.strip()[:200], "", f"line-{index}.json", LAYOUT_LIST, err.problem)
            index += 1
            continue
        if parsed is None:
            continue
        rgb, depth = parsed
        problem = None
        if depth is None:
            found = _depth_for(Path(rgb))
            if found is None:
                problem = ("a line with one path must name a NOCS-style NNNN_color.png "
                           "(give 'RGB DEPTH' otherwise)")
            depth = str(found) if found is not None else ""
        else:
            depth = str(Path(depth))
        output = f"{frame_stem(rgb)}.json"
        if problem is None and output in seen:
            problem = f"output name {output} is already used by another frame of this batch"
        seen.add(output)
        yield FrameTask(index, str(Path(rgb)), depth, output, LAYOUT_LIST, problem)
        index += 1
